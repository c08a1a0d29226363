"""Table 2.6 of two presets side by side: per setting and quantity, both seed means and B − A with a 95 % Welch interval.

    python -m scripts.ch2.compare_presets_table_2_6 A_DIRECTION_JSON B_DIRECTION_JSON OUT_JSON

Each input is the ``direction.json`` that ``scripts/ch2/merge_table_2_6.py`` (or ``reward train``) wrote: its
``finals`` hold one dict per seed and setting. Prints a markdown table and writes the numbers to OUT_JSON.
Made ``docs/results/ch2_paper_literal_20261218_vs_medium.json``.
"""
import json
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.reward.stats import welch_interval

QUANTITIES = {"success_rate": "success rate", "final_goal_distance": "final goal distance (m)",
              "total_infractions": "total infractions", "engine_torque_avg_pct": "avg. torque (%)",
              "engine_avg_power_pct": "avg. power (%)", "fuel_rate_avg_lph": "avg. fuel (L/h)"}


def welch(b, a):
    """Mean of b − mean of a and its 95 % Welch interval as ``(diff, [lo, hi])``."""
    diff, lo, hi = welch_interval(b, a)
    return diff, [lo, hi]


def compare(a_path, b_path, out_path):
    """Print the side-by-side table of the two ``direction.json`` files and write it to ``out_path``."""
    fa, fb = json.load(open(a_path))["finals"], json.load(open(b_path))["finals"]
    rows = []
    print("| setting | quantity | A | B | B − A [95 % Welch] |")
    print("|---|---|---|---|---|")
    for setting in [s for s in fa if s in fb]:
        for key, label in QUANTITIES.items():
            a = [f[key] for f in fa[setting]]
            b = [f[key] for f in fb[setting]]
            diff, ci = welch(b, a)
            rows.append({"setting": setting, "quantity": key, "a_mean": float(np.mean(a)), "b_mean": float(np.mean(b)),
                         "b_minus_a": diff, "ci": ci, "n_a": len(a), "n_b": len(b)})
            print(f"| {setting} | {label} | {np.mean(a):.2f} | {np.mean(b):.2f} | {diff:+.2f} [{ci[0]:+.2f}, {ci[1]:+.2f}] |")
    json.dump({"a": a_path, "b": b_path, "rows": rows}, open(out_path, "w"), indent=1)


def main(argv=None) -> int:
    prog = "python -m scripts.ch2.compare_presets_table_2_6"
    ap = ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    ap.add_argument("a", help="direction.json of preset A")
    ap.add_argument("b", help="direction.json of preset B")
    ap.add_argument("out", help="JSON file to write")
    args = ap.parse_args(argv)
    return run_verb(prog, lambda: compare(args.a, args.b, args.out) or 0)


if __name__ == "__main__":
    sys.exit(main())
