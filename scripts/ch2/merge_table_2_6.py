"""Table 2.6, its direction checks and Fig. 2.12 from reward runs that split the settings between processes.

``jaxprior reward train`` runs its settings one after the other in one process. On the 2-core CPU two
processes, each pinned to one core with half of the settings (``settings=(task,dynamic)`` and
``settings=(safety,dynamic_safety)``), finish in about half the time of one process on both cores. Both
runs simulate the same dataset (same operators and seed) and fit the same priors (same data, seed and
config); this tool checks that their ``dataset/index.csv`` and ``prior.npz`` are byte-identical, then
writes what one run would have written: ``table_2_6.csv|md``, ``table_2_6_ci.csv``, ``direction.json`` and
``fig_2_12.png`` into ``--out``, reading each run's ``summary.json`` and each sub-run's ``metrics.jsonl``.

    python -m scripts.ch2.merge_table_2_6 --runs RUN_A RUN_B --out DIR
    python -m scripts.ch2.merge_table_2_6 --runs RUN_A:task RUN_B RUN_C --out DIR

``RUN:SETTING[,SETTING...]`` takes only those settings of a run (e.g. the Task column of an earlier run whose
Task config is the same: a setting whose prior weights are zero is unaffected by the prior-only options).
A setting may take its seeds from several runs (``seeds=0`` in one, ``seeds=1,2,3,4`` in another); a seed
in two runs is refused, and so are runs of different datasets or priors. Outputs already in ``--out`` are
overwritten only with ``--force``.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import sys
from collections.abc import Sequence

from jaxprior.core.commands import ArgumentParser, refuse_overwrite, run_verb
from jaxprior.core.reporting import read_metrics
from jaxprior.reward import experiment
from jaxprior.reward.dataset import load_dataset

PROG = "python -m scripts.ch2.merge_table_2_6"
#: What the merge writes into ``--out``.
OUTPUTS = ("table_2_6.csv", "table_2_6_ci.csv", "table_2_6.md", "direction.json", "fig_2_12.png")
#: The per-iteration metrics Fig. 2.12 draws.
CURVE_KEYS = ("env_steps", "prior/goal_distance", "prior/dynamic_reward", "prior/safety_reward")


def parse_runs(args: Sequence[str]) -> tuple[list[pathlib.Path], dict[pathlib.Path, list[str]]]:
    """``RUN[:SETTING,...]`` arguments as (run dirs, the settings asked of each run that names some)."""
    runs, wanted = [], {}
    for arg in args:
        path, _, only = arg.partition(":")
        runs.append(pathlib.Path(path))
        if only:
            wanted[runs[-1]] = only.split(",")
    return runs, wanted


def check_same_inputs(runs: Sequence[pathlib.Path]) -> None:
    """Refuse runs whose ``dataset/index.csv`` or ``prior.npz`` differ (not one dataset and prior)."""
    for name in ("dataset/index.csv", "prior.npz"):
        missing = [str(r / name) for r in runs if not (r / name).is_file()]
        if missing:
            raise FileNotFoundError(f"{missing[0]} does not exist; expected a `reward train` run directory")
        found = {hashlib.sha256((r / name).read_bytes()).hexdigest() for r in runs}
        if len(found) != 1:
            raise ValueError(f"{name} differs between {[str(r) for r in runs]}: not one dataset and prior")


def collect(runs: Sequence[pathlib.Path], wanted: dict) -> tuple[dict, dict, dict]:
    """Every setting's finals (one dict per seed), Fig. 2.12 curves and seeds, gathered over ``runs``."""
    finals, curves, seeds_of = {}, {}, {}
    for r in runs:
        summary = json.loads((r / "summary.json").read_text())
        settings = summary["config"]["settings"]
        for setting in wanted.get(r, settings):
            if setting not in settings:
                raise ValueError(f"{r} has no setting {setting}; it has {settings}")
            seeds = list(summary["config"]["seeds"])
            twice = sorted(set(seeds) & set(seeds_of.get(setting, [])))
            if twice:
                raise ValueError(f"setting {setting}: seeds {twice} are in more than one run")
            seeds_of.setdefault(setting, []).extend(seeds)
            finals.setdefault(setting, []).extend(summary["finals"][setting])
            curves.setdefault(setting, [])
            for seed in seeds:
                rows = read_metrics(r / "ppo" / setting / f"seed{seed}" / "metrics.jsonl")
                curves[setting].append({k: [row[k] for row in rows] for k in CURVE_KEYS})
    return finals, curves, seeds_of


def merge(run_args: Sequence[str], out: pathlib.Path, *, force: bool = False) -> list[dict]:
    """Write Table 2.6, ``direction.json`` and Fig. 2.12 of the runs into ``out``; returns the direction checks."""
    refuse_overwrite([out / name for name in OUTPUTS], force)
    runs, wanted = parse_runs(run_args)
    check_same_inputs(runs)
    finals, curves, seeds_of = collect(runs, wanted)
    order = [s for s in experiment.SETTINGS if s in finals]
    dataset = load_dataset(runs[0] / "dataset")
    ranges = experiment.expert_ranges(dataset, dataset.expert_ids)
    iqr = experiment.expert_ranges(dataset, dataset.expert_ids, experiment.EXPERT_IQR)
    out.mkdir(parents=True, exist_ok=True)
    ordered = {s: finals[s] for s in order}
    experiment.write_table(out / "table_2_6.csv", out / "table_2_6.md", ordered, ranges, order, iqr)
    checks = experiment.direction_checks(ordered, ranges)
    checks += experiment.direction_checks(ordered, iqr, "expert IQR", infractions=False)
    (out / "direction.json").write_text(json.dumps({"direction_checks": checks, "finals": finals, "seeds": seeds_of,
                                                    "expert_ranges": ranges, "expert_iqr": iqr},
                                                   indent=1, default=float) + "\n")
    experiment.plot_fig_2_12({s: curves[s] for s in order}, out / "fig_2_12.png")
    return checks


def main(argv: Sequence[str] | None = None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("--runs", nargs="+", required=True, metavar="RUN[:SETTING,...]",
                    help="reward train run directories (optionally only some of their settings)")
    ap.add_argument("--out", required=True, help="directory for table_2_6.*, direction.json, fig_2_12.png")
    ap.add_argument("--force", action="store_true", help="overwrite outputs already in --out")
    args = ap.parse_args(argv)

    def work() -> int:
        out = pathlib.Path(args.out)
        checks = merge(args.runs, out, force=args.force)
        print((out / "table_2_6.md").read_text())
        for c in checks:
            print(c["quantity"], c["measure"], c["setting"], round(c["setting_minus_task"], 3), c["ci"], c["holds"])
        return 0

    return run_verb(PROG, work)


if __name__ == "__main__":
    sys.exit(main())
