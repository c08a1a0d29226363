"""Table 2.6, its direction checks and Fig. 2.12 from reward runs that split the settings between processes.

``jaxprior reward train`` runs its settings one after the other in one process. On the 2-core CPU two
processes, each pinned to one core with half of the settings (``settings=(task,dynamic)`` and
``settings=(safety,dynamic_safety)``), finish in about half the time of one process on both cores. Both
runs simulate the same dataset (same operators and seed) and fit the same priors (same data, seed and
config); this script checks that their ``dataset/index.csv`` and ``prior.npz`` are byte-identical, then
writes what one run would have written: ``table_2_6.csv|md``, ``table_2_6_ci.csv``, ``direction.json`` and
``fig_2_12.png`` into ``--out``, reading each run's ``summary.json`` and each sub-run's ``metrics.jsonl``.

    python docs/results/ch2_merge_table_2_6.py --runs RUN_A RUN_B --out DIR
    python docs/results/ch2_merge_table_2_6.py --runs RUN_A:task RUN_B RUN_C --out DIR

``RUN:SETTING[,SETTING...]`` takes only those settings of a run (e.g. the Task column of an earlier run whose
Task config is the same: a setting whose prior weights are zero is unaffected by the prior-only options).
A setting may take its seeds from several runs (``seeds=0`` in one, ``seeds=1,2,3,4`` in another); a seed
in two runs is refused.
"""

import argparse
import hashlib
import json
import pathlib

from jaxprior.core.reporting import read_metrics
from jaxprior.reward import experiment
from jaxprior.reward.dataset import load_dataset

ap = argparse.ArgumentParser()
ap.add_argument("--runs", nargs="+", required=True)
ap.add_argument("--out", required=True)
args = ap.parse_args()

runs, wanted = [], {}
for arg in args.runs:
    path, _, only = arg.partition(":")
    runs.append(pathlib.Path(path))
    if only:
        wanted[runs[-1]] = only.split(",")
digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
for name in ("dataset/index.csv", "prior.npz"):
    found = {digest(r / name) for r in runs}
    if len(found) != 1:
        raise SystemExit(f"{name} differs between {[str(r) for r in runs]}: not one dataset and prior")
finals, curves, seeds_of = {}, {}, {}
for r in runs:
    summary = json.loads((r / "summary.json").read_text())
    for setting in wanted.get(r, summary["config"]["settings"]):
        if setting not in summary["config"]["settings"]:
            raise SystemExit(f"{r} has no setting {setting}; it has {summary['config']['settings']}")
        seeds = list(summary["config"]["seeds"])
        if set(seeds) & set(seeds_of.get(setting, [])):
            raise SystemExit(f"setting {setting}: seeds {sorted(set(seeds) & set(seeds_of[setting]))} are in more than one run")
        seeds_of.setdefault(setting, []).extend(seeds)  # a setting's seeds may come from several runs
        finals.setdefault(setting, []).extend(summary["finals"][setting])
        curves.setdefault(setting, [])
        for seed in seeds:
            rows = read_metrics(r / "ppo" / setting / f"seed{seed}" / "metrics.jsonl")
            curves[setting].append({k: [row[k] for row in rows] for k in ("env_steps", "prior/goal_distance",
                                                                        "prior/dynamic_reward", "prior/safety_reward")})
order = [s for s in experiment.SETTINGS if s in finals]
dataset = load_dataset(runs[0] / "dataset")
ranges = experiment.expert_ranges(dataset, dataset.expert_ids)
iqr = experiment.expert_ranges(dataset, dataset.expert_ids, experiment.EXPERT_IQR)
out = pathlib.Path(args.out)
out.mkdir(parents=True, exist_ok=True)
experiment.write_table(out / "table_2_6.csv", out / "table_2_6.md", {s: finals[s] for s in order}, ranges, order, iqr)
checks = experiment.direction_checks({s: finals[s] for s in order}, ranges)
checks += experiment.direction_checks({s: finals[s] for s in order}, iqr, "expert IQR", infractions=False)
(out / "direction.json").write_text(json.dumps({"direction_checks": checks, "finals": finals, "seeds": seeds_of,
                                                "expert_ranges": ranges, "expert_iqr": iqr},
                                               indent=1, default=float) + "\n")
experiment.plot_fig_2_12({s: curves[s] for s in order}, out / "fig_2_12.png")
print((out / "table_2_6.md").read_text())
for c in checks:
    print(c["quantity"], c["measure"], c["setting"], round(c["setting_minus_task"], 3), c["ci"], c["holds"])
