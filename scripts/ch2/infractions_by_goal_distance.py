"""Where along the way to the goal the simulated operators commit their infractions.

Reads a dataset of ``jaxprior reward make-dataset`` (here the 200 calibrated operators of seed 0 used by
``ch2_medium_12hz_20261218.md`` and ``ch2_absorbing_20261218.md``) and histograms every counter increment of
Table 2.2 by the bucket-goal distance of the frame it happened in (1 m bins), for the experts and for all
operators, beside the frames spent in each bin. Made ``docs/results/ch2_infractions_by_goal_distance_20261218.json``.

    python -m scripts.ch2.infractions_by_goal_distance DATASET_DIR OUT_JSON
"""

import json
import pathlib
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, refuse_overwrite
from jaxprior.envs.excavator.events import COUNTERS
from jaxprior.reward.dataset import load_dataset

def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.infractions_by_goal_distance", description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="a reward make-dataset directory")
    ap.add_argument("out", help="JSON file to write")
    ap.add_argument("--force", action="store_true", help="overwrite an existing OUT")
    args = ap.parse_args(argv)
    refuse_overwrite([args.out], args.force, "OUT")
    ds = load_dataset(args.dataset)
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
    path = pathlib.Path(args.out)
    path.write_text(json.dumps(out, indent=1) + "\n")
    print("wrote", path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
