"""Table of each deviation's effect on the separation, from the fit-priors output directories named on the command line.

    python -m scripts.ch2.separation_ablation_table OUT_PREFIX LABEL=DIR [LABEL=DIR ...]   (split at the last "=")

Each DIR is a `jaxprior reward fit-priors --out DIR` (or `reward train --run-dir DIR`) directory holding
separation.json and prior.json. Writes OUT_PREFIX.csv (one row per variant and score rule) and prints a markdown
table: ROC AUC with its 95 % bootstrap interval for the combined, dynamic and safety scores, Spearman with the
Table 2.2 score, the dynamics VAE's KL to N(0, I) on the training experts (a collapsed posterior is ~0) and the
s.d. of the dynamic `total` score over the held-out sessions (a collapsed dynamic term is nearly constant).
Made ``docs/results/ch2_ablation_12hz_20261218_separation.csv``.
"""
import csv
import json
import pathlib
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb

PROG = "python -m scripts.ch2.separation_ablation_table"


def row(label, d):
    """The CSV rows (one per score rule) of the fit-priors directory ``d``, labelled ``label``."""
    sep = json.loads((d / "separation.json").read_text())
    prior = json.loads((d / "prior.json").read_text())
    dyn = np.array([s["learned"]["dynamic"] for s in sep["sessions"].values()])
    rows = []
    for rule, s in sep["by_aggregate"].items():
        rows.append({"variant": label, "aggregate": rule, "n_expert": sep["n_expert"], "n_novice": sep["n_novice"],
                     **{f"{k}{part}": v for part in ("", "_dynamic", "_safety")
                        for k, v in (("roc_auc", s[f"roc_auc{part}"]), ("roc_auc_ci_lo", s[f"roc_auc{part}_ci"][0]),
                                     ("roc_auc_ci_hi", s[f"roc_auc{part}_ci"][1]))},
                     "spearman": s["spearman"], "spearman_ci_lo": s["spearman_ci"][0], "spearman_ci_hi": s["spearman_ci"][1],
                     "dynamics_train_kl": prior["final_losses"]["dynamics"]["train_kl"],
                     "dynamic_total_sd": float(dyn.std()) if rule == sep["aggregate"] else float("nan")})
    return rows


def table(prefix, variants):
    """Write ``prefix.csv`` and print the markdown table of the ``LABEL=DIR`` variants."""
    out, pairs = pathlib.Path(prefix), [a.rsplit("=", 1) for a in variants]
    bad = [a for a in variants if "=" not in a]
    if bad:
        raise ValueError(f"expected LABEL=DIR, got {bad[0]!r}")
    rows = [r for label, d in pairs for r in row(label, pathlib.Path(d))]
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
    ci = lambda r, p: f"{r['roc_auc' + p]:.3f} [{r['roc_auc_ci_lo' + p]:.3f}, {r['roc_auc_ci_hi' + p]:.3f}]"
    print("| variant | ROC AUC combined | dynamic | safety | Spearman | dynamics KL (train) | s.d. of dynamic score |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if r["aggregate"] != "total":
            continue
        print(f"| {r['variant']} | {ci(r, '')} | {ci(r, '_dynamic')} | {ci(r, '_safety')} | "
              f"{r['spearman']:.3f} [{r['spearman_ci_lo']:.3f}, {r['spearman_ci_hi']:.3f}] | "
              f"{r['dynamics_train_kl']:.3f} | {r['dynamic_total_sd']:.1f} |")


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("prefix", help="OUT_PREFIX: writes OUT_PREFIX.csv")
    ap.add_argument("variants", nargs="+", help="LABEL=DIR: a fit-priors (or reward train) output directory")
    args = ap.parse_args(argv)
    return run_verb(PROG, lambda: table(args.prefix, args.variants) or 0)


if __name__ == "__main__":
    sys.exit(main())
