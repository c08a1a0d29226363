"""The task-solving frontier of chapter 2's final policies (issue #35, point 1; :mod:`jaxprior.reward.frontier`).

    python -m scripts.ch2.frontier OUT_PREFIX [LABEL=]INPUT ... [--iqr-from FILE] [--resamples 2000]
    python -m scripts.ch2.frontier OUT_PREFIX --committed medium|paper-literal

Each INPUT is a ``reward train`` run directory or a ``summary.json``-like file (``finals``: setting -> one record
per seed). Every policy of every input is pooled by setting (a policy repeated to the last digit in two
files is kept once). For each task measure (final goal distance, success rate) and each claim of the thesis
(Safety and Dynamic+Safety: fewer infractions; Dynamic and Dynamic+Safety: torque, power, fuel closer to the
experts' IQR), a line is fitted per setting and the setting − Task difference at equal task measure is given
with a bootstrap interval over policies, inside the range both cover. Writes OUT_PREFIX.md|json|csv|png.
``--committed`` reads the committed MJX records of docs/results named in :data:`COMMITTED`.
"""

from __future__ import annotations

import json
import pathlib
import sys

from jaxprior.core.commands import ArgumentParser
from jaxprior.reward import frontier

RESULTS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results"
#: Committed records with per-policy rows (``finals``), by family: one dataset (the 200 calibrated operators,
#: seed 0, 12 Hz priors) and one preset each. The expert IQR of files that record none comes from ``iqr``.
COMMITTED = {
    "medium": {
        "iqr": "ch2_absorbing_20261218_safety_direction.json",
        "inputs": {
            "medium 12 Hz": ["ch2_medium_12hz_20261218_summary_task_dynamic.json",
                             "ch2_medium_12hz_20261218_summary_safety_dynamic_safety.json"],
            "medium, absorbing priors": ["ch2_absorbing_20261218_safety_direction.json"],
            "prior_weights=start_distance (Dynamic)": ["ch2_prior_weights_dynamic_20261218_summary_seeds012.json",
                                                       "ch2_prior_weights_dynamic_20261218_summary_seeds34.json"],
            **{f"single deviation {key}": [f"ch2_single_deviation_20261218{tag}_summary_seeds012.json",
                                           f"ch2_single_deviation_20261218{tag}_summary_seeds34.json"]
               for key, tag in (("reward.form=literal", "_literal"), ("ppo.reward_scale=1", "_reward_scale"),
                                ("goal_bonus=0", "b_gb"), ("ppo.value_learning_rate=0.001", "b_vl"),
                                ("infraction.beta=1", "b_be"), ("infraction.grid_max=0", "b_gm"),
                                ("dynamics.level_skip=false", "b_ls"), ("dynamics.decoder_input_dropout=0", "b_dr"))},
            "single deviation ppo.total_env_steps=140000": [
                f"ch2_single_deviation_20261218b_bu_summary_seed{k}.json" for k in range(5)],
        },
    },
    "paper-literal": {
        "iqr": None,
        "inputs": {"paper-literal": ["ch2_paper_literal_20261218_summary_task_dynamic.json",
                                     "ch2_paper_literal_20261218_summary_safety_dynamic_safety.json"]},
    },
}
#: The dataset keys two files must share for one's expert IQR to stand for the other's.
DATASET_KEYS = ("operators", "dataset_seed", "calibration", "frames_per_step")


def _dataset_of(path: pathlib.Path) -> dict | None:
    data = json.loads((path / "summary.json" if path.is_dir() else path).read_text())
    cfg = data.get("config")
    return None if cfg is None else {k: cfg.get(k) for k in DATASET_KEYS}


def gather(inputs: list[tuple[str | None, pathlib.Path]], iqr_from: pathlib.Path | None) -> tuple[list, list]:
    """Every input's records (an input without an expert IQR takes ``iqr_from``'s when both record the same
    dataset keys, or when either records no config: then the caller's word stands), deduplicated."""
    iqr, iqr_dataset = None, None
    if iqr_from is not None:
        _, data = frontier.summary_of(iqr_from)
        if "expert_iqr" not in data:
            raise frontier.FrontierInputError(f"--iqr-from {iqr_from}: records no expert_iqr")
        iqr, iqr_dataset = data["expert_iqr"], _dataset_of(iqr_from)
    records = []
    for label, path in inputs:
        ds = _dataset_of(path) if path.exists() else None
        if iqr_dataset is not None and ds is not None and ds != iqr_dataset:
            use = None  # another dataset: its own expert_iqr or none
        else:
            use = iqr
        records += frontier.load_records(path, label=label, expert_iqr=use)
    return frontier.dedupe(records)


def _parse_input(text: str) -> tuple[str | None, pathlib.Path]:
    label, sep, path = text.partition("=")
    return (label, pathlib.Path(path)) if sep and not pathlib.Path(text).exists() else (None, pathlib.Path(text))


def main(argv=None) -> int:
    p = ArgumentParser(prog="python -m scripts.ch2.frontier", description=__doc__.split("\n\n")[0])
    p.add_argument("out_prefix", type=pathlib.Path, help="write OUT_PREFIX.md|json|csv|png")
    p.add_argument("inputs", nargs="*", help="[LABEL=]run directory or summary.json-like file")
    p.add_argument("--committed", choices=sorted(COMMITTED), help="read the committed records of this family")
    p.add_argument("--results", type=pathlib.Path, default=RESULTS, help="where --committed reads (docs/results)")
    p.add_argument("--iqr-from", type=pathlib.Path, help="expert_iqr for inputs that record none (same dataset)")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--title", default="Chapter 2: the task-solving frontier of the final policies")
    args = p.parse_args(argv)
    if bool(args.committed) == bool(args.inputs):
        p.error("give INPUT paths or --committed FAMILY (one of them)")
    if args.resamples < 1:
        p.error(f"--resamples must be >= 1, got {args.resamples}")
    if args.committed:
        fam = COMMITTED[args.committed]
        inputs = [(label, args.results / f) for label, files in fam["inputs"].items() for f in files]
        iqr_from = args.results / fam["iqr"] if fam["iqr"] else args.iqr_from
    else:
        inputs, iqr_from = [_parse_input(t) for t in args.inputs], args.iqr_from
    try:
        records, dropped = gather(inputs, iqr_from)
    except frontier.FrontierInputError as e:
        print(f"{p.prog}: {e}", file=sys.stderr)
        return 2
    sources = sorted({str(path) for _, path in inputs})
    notes = ("Sources (per-policy `finals`): " + ", ".join(f"`{pathlib.Path(s).name}`" for s in sources) + "."
             + (f" Expert IQR for files without one: `{iqr_from.name}`." if iqr_from else "")
             + (f" {len(dropped)} policies repeated from another file kept once ("
                + ", ".join(sorted({f"`{pathlib.Path(a).name}` = `{pathlib.Path(b).name}`" for a, b in dropped}))
                + ")." if dropped else "") + "\n")
    result = frontier.write_report(records, args.out_prefix, title=args.title, notes=notes, n=args.resamples)
    print(f"{args.out_prefix}.md: {sum(result['n_policies'].values())} policies "
          f"({', '.join(f'{s} {k}' for s, k in result['n_policies'].items())})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
