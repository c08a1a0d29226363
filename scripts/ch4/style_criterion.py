"""Style criterion of thesis ch. 4 (Fig. 4.4-4.5) read off finished curricula run with every threshold off.

    python -m scripts.ch4.style_criterion OUT_PREFIX LABEL=RUN_DIR [LABEL=RUN_DIR ...]


Each RUN_DIR is a ``jaxprior stride train`` run made with ``style_threshold=99 task_threshold=99
survival_threshold=0`` (no behaviour stops early), so its ``metrics.jsonl`` holds the whole curve up to the cap.
For every (label, method, behaviour) and every candidate criterion below, the first iteration at which the
criterion holds is found by :func:`jaxprior.stride.curriculum.success_step` (the curriculum's own rule:
trailing means over 5 iterations, from iteration 10, as the cpu preset), as if the run had used it, with
``style_from_below``: a style threshold counts as reached only from below (an untrained discriminator pays
about log 2 to any motion, so every curve starts above the thresholds here and must first fall under one). ``d_trained_at`` (the
first iteration at which D's trailing accuracy reaches 0.95) is reported beside it.
A behaviour after the first starts from the previous behaviour's policy at the cap, not at its success
iteration: that is where this post-hoc reading differs from a run that stops at the criterion.

Writes OUT_PREFIX.csv (one row per run, behaviour, criterion: first iteration or empty), OUT_PREFIX_curves.csv
(means over blocks of 25 iterations) and OUT_PREFIX_curves.png. Made ``docs/results/ch4_style_criterion_20261217*``.
"""

import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.stride.curriculum import CurriculumConfig, success_step

# (name, style threshold, task threshold, survival fraction). BCE style reward r = -log(1 - D) (AMP hook):
# an agent the discriminator cannot tell from the reference (D = 0.5) earns log 2 = 0.693; r >= 0.357 means
# D still gives its windows >= 30 % probability of being reference (1 - e^-0.357 = 0.30), r >= 0.105
# means >= 10 %. Heading task reward exp(-0.25 (v* - d*.v)^2): standing still earns E[exp(-0.25 v*^2)] =
# 0.669 for v* ~ U[0.5, 2], so 0.70 needs about 0.1 m/s of progress along the commanded heading.
CRITERIA = (
    ("balance (cpu preset)", 0.0, 0.0, 0.9),
    ("style>=0.105 (D>=10%)", 0.105, 0.0, 0.0),
    ("style>=0.357 (D>=30%)", 0.357, 0.0, 0.0),
    ("style>=0.357 and task>=0.70", 0.357, 0.70, 0.0),
    ("task>=0.70", 0.0, 0.70, 0.0),
)
KEYS = ("amp/style_reward", "amp/task_reward", "episode_length", "amp/accuracy")
BLOCK = 25


def runs(spec):
    """(label, method, behaviour dir, metrics rows) of every behaviour of every ``LABEL=RUN_DIR``."""
    for item in spec:
        label, _, path = item.partition("=")
        root = Path(path)
        for method_dir in sorted(p for p in root.iterdir() if p.is_dir()):
            for beh_dir in sorted(p for p in method_dir.iterdir() if (p / "metrics.jsonl").exists()):
                rows = [json.loads(line) for line in (beh_dir / "metrics.jsonl").read_text().splitlines() if line]
                yield label, method_dir.name, beh_dir.name, rows


def d_trained(rows, window=5, accuracy=0.95):
    """First iteration at which D's trailing accuracy (agent vs reference windows) reaches ``accuracy``."""
    acc = np.asarray([r.get("amp/accuracy", np.nan) for r in rows], float)
    for t in range(window - 1, len(rows)):
        if np.mean(acc[t - window + 1:t + 1]) >= accuracy:
            return int(rows[t]["step"])
    return None


def criterion_table(prefix, spec):
    """Write OUT_PREFIX.csv, OUT_PREFIX_curves.csv and OUT_PREFIX_curves.png for the ``LABEL=RUN_DIR`` runs."""
    base = CurriculumConfig(success_window=5, min_updates=10, style_from_below=True)
    table, curves = [], []
    for label, method, beh, rows in runs(spec):
        trained = d_trained(rows)
        for name, style, task, surv in CRITERIA:
            cfg = dataclasses.replace(base, style_threshold=style, task_threshold=task, survival_threshold=surv,
                                      ppo=dataclasses.replace(base.ppo, episode_length=64))
            step = success_step(rows, cfg)
            table.append({"run": label, "method": method, "behaviour": beh, "iterations": len(rows),
                          "d_trained_at": trained or "", "criterion": name,
                          "first_iteration": "" if step is None else step})
        arr = {k: np.asarray([r.get(k, np.nan) for r in rows], float) for k in KEYS}
        for i in range(0, len(rows), BLOCK):
            curves.append({"run": label, "method": method, "behaviour": beh, "iteration": i + BLOCK,
                           **{k: round(float(np.nanmean(arr[k][i:i + BLOCK])), 4) for k in KEYS}})
    with open(f"{prefix}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    with open(f"{prefix}_curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(curves[0]))
        w.writeheader()
        w.writerows(curves)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = sorted({(c["run"], c["method"], c["behaviour"]) for c in curves})
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for key, ax in zip(KEYS[:3], axes):
        for g in groups:
            pts = [c for c in curves if (c["run"], c["method"], c["behaviour"]) == g]
            ax.plot([p["iteration"] for p in pts], [p[key] for p in pts], label=" / ".join(g))
        ax.set_title(f"{key} (mean per {BLOCK} iterations)")
        ax.set_xlabel("PPO iteration")
    axes[0].axhline(np.log(2), color="grey", ls=":", lw=1)
    axes[0].axhline(0.357, color="grey", ls="--", lw=1)
    axes[1].axhline(0.70, color="grey", ls="--", lw=1)
    axes[0].set_yscale("log")
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{prefix}_curves.png", dpi=110)
    for row in table:
        print(row)


def main(argv=None) -> int:
    prog = "python -m scripts.ch4.style_criterion"
    ap = ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    ap.add_argument("prefix", help="OUT_PREFIX of the CSVs and the PNG")
    ap.add_argument("runs", nargs="+", help="LABEL=RUN_DIR: a stride train run with every threshold off")
    args = ap.parse_args(argv)
    return run_verb(prog, lambda: criterion_table(args.prefix, args.runs) or 0)


if __name__ == "__main__":
    sys.exit(main())
