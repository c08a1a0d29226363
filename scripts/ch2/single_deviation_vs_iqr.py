"""A single-deviation variant's Dynamic column against the experts' interquartile range, beside `medium`'s.

    python -m scripts.ch2.single_deviation_vs_iqr MEDIUM_IQR_DIRECTION_JSON SETTING OUT_JSON RUN_DIR[,RUN_DIR...]

MEDIUM_IQR_DIRECTION_JSON holds `medium`'s finals and the experts' IQR (ch2_medium_12hz_20261218_iqr_direction.json).
For torque, power and fuel, each policy's distance to the IQR (0 inside it, else to the nearer end; the measure of
`experiment.direction_checks`) is compared as variant − Task and variant − `medium`'s SETTING, each with a 95 %
Welch interval (`jaxprior.reward.stats.welch_interval`). Negative = closer to the experts than the reference.
Made the IQR tables of ``docs/results/ch2_single_deviation_20261218b.md``.
"""
import json
import pathlib
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.reward.experiment import TABLE_ROWS
from jaxprior.reward.stats import distance_to_range, welch_interval


def compare(medium_path, setting, out_path, dirs):
    """Print and write (``out_path``) the variant's distances to the experts' IQR against Task's and `medium`'s."""
    medium = json.loads(pathlib.Path(medium_path).read_text())
    finals, iqr = medium["finals"], medium["expert_iqr"]
    variant = []
    for d in dirs.split(","):
        variant += json.loads((pathlib.Path(d) / "summary.json").read_text())["finals"][setting]
    out = {"medium": medium_path, "setting": setting, "run_dirs": dirs.split(","), "expert_iqr": iqr, "rows": {}}
    print(f"| quantity | IQR | variant mean (distance) | − Task [95 % Welch] | − medium {setting} [95 % Welch] |")
    print("|---|---|---|---|---|")
    for label, key in TABLE_ROWS.items():
        lo, hi = iqr[label]

        def dist(fs):
            return distance_to_range([f[key] for f in fs], lo, hi)

        dv, dt, dm = dist(variant), dist(finals["task"]), dist(finals[setting])
        vs_task, vs_med = welch_interval(dv, dt), welch_interval(dv, dm)
        out["rows"][label] = {"variant_mean": float(np.mean([f[key] for f in variant])), "variant_distance": dv.tolist(),
                              "task_distance": dt.tolist(), "medium_distance": dm.tolist(),
                              "minus_task": list(vs_task), "minus_medium": list(vs_med)}
        print(f"| {label} | {lo:.1f}–{hi:.1f} | {np.mean([f[key] for f in variant]):.2f} ({dv.mean():.2f}) | "
              f"{vs_task[0]:+.2f} [{vs_task[1]:+.2f}, {vs_task[2]:+.2f}] | {vs_med[0]:+.2f} [{vs_med[1]:+.2f}, {vs_med[2]:+.2f}] |")
    pathlib.Path(out_path).write_text(json.dumps(out, indent=1) + "\n")


def main(argv=None) -> int:
    prog = "python -m scripts.ch2.single_deviation_vs_iqr"
    ap = ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    ap.add_argument("medium", help="direction.json with medium's finals and expert_iqr")
    ap.add_argument("setting", help="the setting compared, e.g. dynamic")
    ap.add_argument("out", help="JSON file to write")
    ap.add_argument("run_dirs", help="RUN_DIR[,RUN_DIR...]: reward train run dirs of the variant")
    args = ap.parse_args(argv)
    return run_verb(prog, lambda: compare(args.medium, args.setting, args.out, args.run_dirs) or 0)


if __name__ == "__main__":
    sys.exit(main())
