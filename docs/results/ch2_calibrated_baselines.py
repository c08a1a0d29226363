"""Single-feature baselines on the held-out sessions of a separation.json (as ch2_medium_separation_baselines.json)."""
import json, sys
import numpy as np
from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import load_dataset
from jaxprior.reward.kl_reward import bootstrap_ci, roc_auc, spearman

ds = load_dataset(sys.argv[1]); sep = json.load(open(sys.argv[2]))
ids = list(sep["sessions"]); lab = np.array([sep["sessions"][i]["expert"] for i in ids]); true = np.array([sep["sessions"][i]["table_2_2_score"] for i in ids])
feats = {
    "safety infraction count (5 Table 2.3 counters)": lambda s: sum(s.counter_totals()[c] for c in events.SAFETY_INPUTS),
    "session length (steps)": lambda s: s.steps,
    "final average engine power %": lambda s: s["engine_avg_power_pct"][-1],
    "final average engine torque %": lambda s: s["engine_torque_avg_pct"][-1],
    "final average fuel rate": lambda s: s["fuel_rate_avg_lph"][-1],
}
out = {}
for name, f in feats.items():
    v = -np.array([float(f(ds[i])) for i in ids])  # negated: higher = more expert-like
    pos, neg = v[lab], v[~lab]
    out[name] = {"roc_auc": roc_auc(v, lab),
                 "roc_auc_ci": bootstrap_ci(lambda p, q: roc_auc(np.r_[p, q], np.r_[np.ones(len(p), bool), np.zeros(len(q), bool)]), pos, neg, n=1000, seed=0),
                 "spearman": spearman(v, true)}
    print(f"{name}: AUC {out[name]['roc_auc']:.3f} [{out[name]['roc_auc_ci'][0]:.3f}, {out[name]['roc_auc_ci'][1]:.3f}] spearman {out[name]['spearman']:.3f}")
json.dump(out, open(sys.argv[3], "w"), indent=1)
