"""Per-group statistics of a simulated dataset: expert/novice and skill bands (the results doc of the calibration).

    python -m scripts.ch2.dataset_group_stats OUT_JSON NAME=DATASET_DIR [NAME=DATASET_DIR ...]

Each DATASET_DIR is a ``reward make-dataset`` directory (its ``operators.json`` gives each operator's skill).
Made ``docs/results/ch2_calibrated_dataset_stats.json`` (see ``docs/results/ch2_calibrated_dataset.md``).
"""
import json
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser
from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import load_dataset
from jaxprior.reward.stats import t_interval

THESIS = {"torque_pct": (24.0, 34.0), "power_pct": (10.0, 20.0), "fuel_lph": (3.0, 5.0)}
PENALISED = tuple(c for c in events.COUNTERS if events.PENALTIES[c] != 0)


def rows_of(d):
    ds = load_dataset(d)
    meta = json.load(open(f"{d}/operators.json"))
    skill = np.asarray(meta["params"]["skill"])
    rows = []
    for sid in ds.ids:
        s, r = ds[sid], ds.index[sid]
        tot = s.counter_totals()
        rows.append({"id": sid, "expert": bool(r.expert), "skill": float(skill[int(sid.split("_")[1])]),
                     "torque_pct": float(s["engine_torque_avg_pct"][-1]), "power_pct": float(s["engine_avg_power_pct"][-1]),
                     "fuel_lph": float(s["fuel_rate_avg_lph"][-1]), "fuel_pct": float(s["fuel_rate_avg_pct"][-1]),
                     "rpm_pct": float(s["engine_rpm_avg_pct"][-1]),
                     "infractions": float(sum(tot[c] for c in PENALISED)),
                     "safety_infractions": float(sum(tot[c] for c in events.SAFETY_INPUTS)),
                     "steps": float(r.steps), "score": float(r.score)})
    return rows, meta


KEYS = ("torque_pct", "power_pct", "fuel_lph", "fuel_pct", "rpm_pct", "infractions", "safety_infractions", "steps", "score", "skill")


def stats(rows):
    out = {"n": len(rows)}
    for k in KEYS:
        v = [r[k] for r in rows]
        if not v:
            continue
        m, lo, hi = t_interval(v)
        out[k] = {"mean": m, "ci95": [lo, hi], "min": float(np.min(v)), "max": float(np.max(v)),
                  "median": float(np.median(v))}
    return out


def summary(d):
    rows, meta = rows_of(d)
    groups = {"expert": [r for r in rows if r["expert"]], "novice": [r for r in rows if not r["expert"]]}
    bands = [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.01)]
    for lo, hi in bands:
        groups[f"skill {lo:.1f}-{min(hi, 1.0):.1f}"] = [r for r in rows if lo <= r["skill"] < hi]
    out = {"dataset": d, "calibration": meta.get("calibration", "uncalibrated (no name in operators.json)"),
           "sessions": len(rows), "dropped_physics_failure": meta.get("dropped_physics_failure", []),
           "groups": {g: stats(v) for g, v in groups.items()},
           "thesis_expert_column": {"torque_pct": "24-34", "power_pct": "10-20", "fuel_lph": "3-5 (printed 'in %', read as L/h)",
                                    "infractions": "0"}}
    inside = {}
    for g in ("expert", "novice"):
        inside[g] = {k: float(np.mean([lo <= r[k] <= hi for r in groups[g]])) for k, (lo, hi) in THESIS.items()}
        inside[g]["all_three"] = float(np.mean([all(lo <= r[k] <= hi for k, (lo, hi) in THESIS.items()) for r in groups[g]]))
        inside[g]["above_upper_bound"] = {k: float(np.mean([r[k] > hi for r in groups[g]])) for k, (lo, hi) in THESIS.items()}
    out["fraction_inside_thesis_expert_range"] = inside
    sk = np.array([r["skill"] for r in rows])
    out["pearson_with_skill"] = {k: float(np.corrcoef(sk, [r[k] for r in rows])[0, 1]) for k in KEYS if k != "skill"}
    out["sessions_list"] = rows
    return out


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m scripts.ch2.dataset_group_stats", description=__doc__.splitlines()[0])
    ap.add_argument("out", help="JSON file to write")
    ap.add_argument("datasets", nargs="+", help="NAME=DATASET_DIR")
    args = ap.parse_args(argv)
    res = {name: summary(d) for name, d in (a.split("=", 1) for a in args.datasets)}
    with open(args.out, "w") as f:
        json.dump(res, f, indent=1)
    for name, s in res.items():
        print(f"## {name}: {s['sessions']} sessions, calibration {s['calibration']}")
        print("| group | n | torque % | power % | fuel L/h | infractions | steps | Table 2.2 score | skill |")
        print("|---|---|---|---|---|---|---|---|---|")
        for g, st in s["groups"].items():
            if st["n"] == 0:
                continue
            f = lambda k: f"{st[k]['mean']:.1f} [{st[k]['ci95'][0]:.1f}, {st[k]['ci95'][1]:.1f}]"
            print(f"| {g} | {st['n']} | {f('torque_pct')} | {f('power_pct')} | {f('fuel_lph')} | {f('infractions')} | "
                  f"{st['steps']['mean']:.0f} [{st['steps']['ci95'][0]:.0f}, {st['steps']['ci95'][1]:.0f}] | {f('score')} | {st['skill']['mean']:.2f} |")
        print("inside:", json.dumps(s["fraction_inside_thesis_expert_range"]))
        print("pearson with skill:", json.dumps({k: round(v, 2) for k, v in s["pearson_with_skill"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
