"""Single-feature baselines on the held-out sessions of a separation.json (as ch2_medium_separation_baselines.json).

    python -m scripts.ch2.single_feature_baselines DATASET_DIR SEPARATION_JSON OUT_JSON

Each feature (the safety infraction count, the session length, the final average power, torque and fuel rate),
negated so that higher means more expert-like, is scored like a prior: ROC AUC (expert vs novice) with its 95 %
stratified bootstrap interval (1,000 resamples, seed 0) and Spearman with the Table 2.2 score: the baselines of
``docs/results/ch2_calibrated_separation.md``.
"""

import json
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import load_dataset
from jaxprior.reward.stats import bootstrap_ci, roc_auc, spearman

PROG = "python -m scripts.ch2.single_feature_baselines"
FEATURES = {
    "safety infraction count (5 Table 2.3 counters)": lambda s: sum(s.counter_totals()[c] for c in events.SAFETY_INPUTS),
    "session length (steps)": lambda s: s.steps,
    "final average engine power %": lambda s: s["engine_avg_power_pct"][-1],
    "final average engine torque %": lambda s: s["engine_torque_avg_pct"][-1],
    "final average fuel rate": lambda s: s["fuel_rate_avg_lph"][-1],
}


def baselines(dataset_dir, separation_json, out_json) -> dict:
    """Score every feature of :data:`FEATURES` on the sessions of ``separation_json``; write ``out_json``."""
    ds = load_dataset(dataset_dir)
    with open(separation_json) as f:
        sep = json.load(f)
    ids = list(sep["sessions"])
    expert = np.array([sep["sessions"][i]["expert"] for i in ids])
    true = np.array([sep["sessions"][i]["table_2_2_score"] for i in ids])
    out = {}
    for name, feature in FEATURES.items():
        v = -np.array([float(feature(ds[i])) for i in ids])  # negated: higher = more expert-like
        pos, neg = v[expert], v[~expert]
        auc = lambda p, q: roc_auc(np.r_[p, q], np.r_[np.ones(len(p), bool), np.zeros(len(q), bool)])  # noqa: E731
        out[name] = {"roc_auc": roc_auc(v, expert), "roc_auc_ci": bootstrap_ci(auc, pos, neg, n=1000, seed=0),
                     "spearman": spearman(v, true)}
        print(f"{name}: AUC {out[name]['roc_auc']:.3f} [{out[name]['roc_auc_ci'][0]:.3f}, "
              f"{out[name]['roc_auc_ci'][1]:.3f}] spearman {out[name]['spearman']:.3f}")
    with open(out_json, "w") as f:
        json.dump(out, f, indent=1)
    return out


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("dataset", help="a reward make-dataset directory")
    ap.add_argument("separation", help="separation.json of fit-priors (its sessions are scored)")
    ap.add_argument("out", help="JSON file to write")
    args = ap.parse_args(argv)
    return run_verb(PROG, lambda: baselines(args.dataset, args.separation, args.out) and 0 or 0)


if __name__ == "__main__":
    sys.exit(main())
