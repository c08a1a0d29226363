"""Where along the way to the goal the simulated operators commit their infractions.

Reads a dataset of ``jaxprior reward make-dataset`` (here the 200 calibrated operators of seed 0 used by
``ch2_medium_12hz_20261218.md`` and ``ch2_absorbing_20261218.md``) and histograms every counter increment of
Table 2.2 by the bucket-goal distance of the frame it happened in (1 m bins), for the experts and for all
operators, beside the frames spent in each bin. Writes ``ch2_infractions_by_goal_distance_20261218.json``.

    PYTHONPATH=. python docs/results/ch2_infractions_by_goal_distance_20261218.py DATASET_DIR
"""

import json
import pathlib
import sys

import numpy as np

from jaxprior.envs.excavator.events import COUNTERS
from jaxprior.reward.dataset import load_dataset

ds = load_dataset(sys.argv[1])
edges = np.arange(0.0, 12.0, 1.0)
out = {"bin_edges_m": edges.tolist(), "sessions": len(ds.ids), "experts": len(ds.expert_ids)}
for group, ids in (("experts", ds.expert_ids), ("all", ds.ids)):
    frames = np.zeros(len(edges) - 1)
    counts = {c: np.zeros(len(edges) - 1) for c in COUNTERS}
    for i in ids:
        session = ds[i]
        dist = np.asarray(session["bucket_goal_distance"])
        frames += np.histogram(dist, edges)[0]
        for c in COUNTERS:
            counts[c] += np.histogram(dist, edges, weights=np.asarray(session[c]))[0]
    total = sum(counts.values())
    out[group] = {"frames": frames.astype(int).tolist(), "infractions": total.astype(int).tolist(),
                  "by_counter": {c: v.astype(int).tolist() for c, v in counts.items()},
                  "share_within_2m": float(total[:2].sum() / total.sum()),
                  "share_within_4m": float(total[:4].sum() / total.sum())}
    print(group, out[group]["infractions"], round(out[group]["share_within_2m"], 3), round(out[group]["share_within_4m"], 3))
path = pathlib.Path(__file__).with_suffix(".json")
path.write_text(json.dumps(out, indent=1) + "\n")
print("wrote", path)
