"""One deviation of `medium` switched to the thesis' value, for one setting: its Table 2.6 column against `medium`'s.

    python -m scripts.ch2.single_deviation_vs_medium MEDIUM_DIRECTION_JSON SETTING OUT_JSON LABEL=RUN_DIR[,RUN_DIR...] ...

MEDIUM_DIRECTION_JSON holds `medium`'s finals (Task and SETTING, e.g. ch2_medium_12hz_20261218_direction.json).
Each LABEL names one variant whose SETTING seeds are spread over the `reward train` run dirs after "=" (their
summary.json finals are concatenated; a seed in two dirs is refused). For each variant and quantity it prints
the mean [95 % t-interval], variant − Task and variant − `medium`'s SETTING, both with 95 % Welch intervals.
Made the ``*_single_deviation*`` tables of ``docs/results/ch2_single_deviation_20261218.md`` and ``…b.md``.
"""
import json
import pathlib
import sys

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.reward.stats import t_interval
from scripts.ch2.compare_presets_table_2_6 import QUANTITIES, welch


def variant_finals(dirs, setting):
    """The ``setting`` finals of the ``summary.json`` of every run dir, and their seeds (a seed in two is refused)."""
    finals, seeds = [], []
    for d in dirs:
        s = json.loads((pathlib.Path(d) / "summary.json").read_text())
        new = list(s["config"]["seeds"])
        if set(new) & set(seeds):
            raise ValueError(f"seeds {sorted(set(new) & set(seeds))} are in more than one run dir")
        seeds += new
        finals += s["finals"][setting]
    return finals, seeds


def compare(medium_path, setting, out_path, variants):
    """Print and write (``out_path``) each ``LABEL=RUN_DIR[,RUN_DIR...]`` variant's column against `medium`'s."""
    medium = json.loads(pathlib.Path(medium_path).read_text())["finals"]
    out = {"medium": medium_path, "setting": setting, "variants": {}}
    print(f"| variant ({setting}) | quantity | mean [95 % t] | − Task [95 % Welch] | − medium {setting} [95 % Welch] |")
    print("|---|---|---|---|---|")
    for arg in variants:
        label, _, dirs = arg.rpartition("=")
        finals, seeds = variant_finals(dirs.split(","), setting)
        rows = {}
        for key, name in QUANTITIES.items():
            v = [f[key] for f in finals]
            m, lo, hi = t_interval(v)
            d_task, ci_task = welch(v, [f[key] for f in medium["task"]])
            d_med, ci_med = welch(v, [f[key] for f in medium[setting]])
            rows[key] = {"mean": m, "ci": [lo, hi], "minus_task": d_task, "minus_task_ci": ci_task,
                         "minus_medium": d_med, "minus_medium_ci": ci_med, "per_seed": v}
            print(f"| {label} | {name} | {m:.2f} [{lo:.2f}, {hi:.2f}] | {d_task:+.2f} [{ci_task[0]:+.2f}, {ci_task[1]:+.2f}] | "
                  f"{d_med:+.2f} [{ci_med[0]:+.2f}, {ci_med[1]:+.2f}] |")
        out["variants"][label] = {"run_dirs": dirs.split(","), "seeds": seeds, "quantities": rows}
    pathlib.Path(out_path).write_text(json.dumps(out, indent=1) + "\n")


def main(argv=None) -> int:
    prog = "python -m scripts.ch2.single_deviation_vs_medium"
    ap = ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    ap.add_argument("medium", help="direction.json with medium's finals (Task and SETTING)")
    ap.add_argument("setting", help="the setting compared, e.g. safety")
    ap.add_argument("out", help="JSON file to write")
    ap.add_argument("variants", nargs="+", help="LABEL=RUN_DIR[,RUN_DIR...] (reward train run dirs of the variant)")
    args = ap.parse_args(argv)
    return run_verb(prog, lambda: compare(args.medium, args.setting, args.out, args.variants) or 0)


if __name__ == "__main__":
    sys.exit(main())
