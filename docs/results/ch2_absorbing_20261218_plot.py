"""Fig.: the two 262,144-step probes of ch2_absorbing_20261218.md (goal distance and the prior rewards per
PPO iteration), beside the 65,536-step Task seed 0 of ch2_medium_12hz_20261218.md when its run dir is given.

    python docs/results/ch2_absorbing_20261218_plot.py [TASK_SEED0_METRICS_JSONL]
"""

import csv
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

here = pathlib.Path(__file__).parent
rows = list(csv.DictReader(open(here / "ch2_absorbing_20261218_long_probe_curves.csv")))
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for setting, colour in (("safety", "tab:green"), ("dynamic_safety", "tab:purple")):
    r = [x for x in rows if x["setting"] == setting]
    steps = [int(x["env_steps"]) for x in r]
    axes[0].plot(steps, [float(x["goal_distance"]) for x in r], color=colour, label=f"{setting} (seed 0)")
    axes[1].plot(steps, [float(x["safety_reward"]) for x in r], color=colour, label=f"R_S, {setting}")
    axes[1].plot(steps, [float(x["dynamic_reward"]) for x in r], color=colour, ls="--", label=f"R_D, {setting}")
if len(sys.argv) > 1:
    task = [json.loads(line) for line in open(sys.argv[1])]
    axes[0].plot([t["env_steps"] for t in task], [t["prior/goal_distance"] for t in task], color="tab:blue",
                 label="task (seed 0, 65,536 steps)")
axes[0].axhline(0.3, color="k", lw=0.8, ls=":", label="goal tolerance 0.3 m")
axes[0].set(xlabel="agent steps (12 Hz)", ylabel="bucket-goal distance (m), rollout mean", title="Goal distance")
axes[1].set(xlabel="agent steps (12 Hz)", ylabel="per-step reward, rollout mean", title="Prior rewards")
for ax in axes:
    ax.legend(fontsize=7)
fig.tight_layout()
fig.savefig(here / "ch2_absorbing_20261218_long_probe.png", dpi=110)
print("wrote", here / "ch2_absorbing_20261218_long_probe.png")
