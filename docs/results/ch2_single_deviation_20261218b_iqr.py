"""A single-deviation variant's Dynamic column against the experts' interquartile range, beside `medium`'s.

Usage: python ch2_single_deviation_20261218b_iqr.py MEDIUM_IQR_DIRECTION_JSON SETTING OUT_JSON RUN_DIR[,RUN_DIR...]
MEDIUM_IQR_DIRECTION_JSON holds `medium`'s finals and the experts' IQR (ch2_medium_12hz_20261218_iqr_direction.json).
For torque, power and fuel, each policy's distance to the IQR (0 inside it, else to the nearer end; the measure of
`experiment.direction_checks`) is compared as variant − Task and variant − `medium`'s SETTING, each with a 95 %
Welch interval (`experiment.welch_interval`). Negative = closer to the experts than the reference.
"""
import json
import pathlib
import sys

import numpy as np

from jaxprior.reward.experiment import TABLE_ROWS, distance_to_range, welch_interval


def main(medium_path, setting, out_path, dirs):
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


if __name__ == "__main__":
    main(*sys.argv[1:5])
