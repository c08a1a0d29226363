"""One deviation of `medium` switched to the thesis' value, for one setting: its Table 2.6 column against `medium`'s.

Usage: python ch2_single_deviation_20261218.py MEDIUM_DIRECTION_JSON SETTING OUT_JSON LABEL=RUN_DIR[,RUN_DIR...] ...
MEDIUM_DIRECTION_JSON holds `medium`'s finals (Task and SETTING, e.g. ch2_medium_12hz_20261218_direction.json).
Each LABEL names one variant whose SETTING seeds are spread over the `reward train` run dirs after "=" (their
summary.json finals are concatenated; a seed in two dirs is refused). For each variant and quantity it prints
the mean [95 % t-interval], variant − Task and variant − `medium`'s SETTING, both with 95 % Welch intervals.
"""
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from ch2_paper_literal_20261218_compare import QUANTITIES, welch  # noqa: E402

from jaxprior.reward.experiment import t_interval  # noqa: E402


def variant_finals(dirs, setting):
    finals, seeds = [], []
    for d in dirs:
        s = json.loads((pathlib.Path(d) / "summary.json").read_text())
        new = list(s["config"]["seeds"])
        if set(new) & set(seeds):
            raise SystemExit(f"seeds {sorted(set(new) & set(seeds))} are in more than one run dir")
        seeds += new
        finals += s["finals"][setting]
    return finals, seeds


def main(medium_path, setting, out_path, variants):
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


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:])
