"""Fig.: the two 262,144-step probes of ch2_absorbing_20261218.md (goal distance and the prior rewards per
PPO iteration), beside the 65,536-step Task seed 0 of ch2_medium_12hz_20261218.md when its metrics are given.

    python -m scripts.ch2.plot_absorbing_probes OUT_PNG [--curves CSV] [--task TASK_SEED0_METRICS_JSONL]

Made ``docs/results/ch2_absorbing_20261218_long_probe.png`` from
``docs/results/ch2_absorbing_20261218_long_probe_curves.csv`` (the default ``--curves``).
"""

import csv
import json
import pathlib
import sys

from jaxprior.core.commands import ArgumentParser, refuse_overwrite, run_verb

PROG = "python -m scripts.ch2.plot_absorbing_probes"
CURVES = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results" / "ch2_absorbing_20261218_long_probe_curves.csv"


def plot(out_png, curves=CURVES, task_metrics=None) -> pathlib.Path:
    """Draw the probes' curves (``curves``: CSV with setting, env_steps, goal_distance, safety_reward,
    dynamic_reward) and, if given, Task seed 0's goal distance from its ``metrics.jsonl``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(curves) as f:
        rows = list(csv.DictReader(f))
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for setting, colour in (("safety", "tab:green"), ("dynamic_safety", "tab:purple")):
        r = [x for x in rows if x["setting"] == setting]
        steps = [int(x["env_steps"]) for x in r]
        axes[0].plot(steps, [float(x["goal_distance"]) for x in r], color=colour, label=f"{setting} (seed 0)")
        axes[1].plot(steps, [float(x["safety_reward"]) for x in r], color=colour, label=f"R_S, {setting}")
        axes[1].plot(steps, [float(x["dynamic_reward"]) for x in r], color=colour, ls="--", label=f"R_D, {setting}")
    if task_metrics is not None:
        with open(task_metrics) as f:
            task = [json.loads(line) for line in f]
        axes[0].plot([t["env_steps"] for t in task], [t["prior/goal_distance"] for t in task], color="tab:blue",
                     label="task (seed 0, 65,536 steps)")
    axes[0].axhline(0.3, color="k", lw=0.8, ls=":", label="goal tolerance 0.3 m")
    axes[0].set(xlabel="agent steps (12 Hz)", ylabel="bucket-goal distance (m), rollout mean", title="Goal distance")
    axes[1].set(xlabel="agent steps (12 Hz)", ylabel="per-step reward, rollout mean", title="Prior rewards")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return pathlib.Path(out_png)


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("out", help="PNG to write")
    ap.add_argument("--curves", default=str(CURVES), help="the probes' curves CSV (default: the committed one)")
    ap.add_argument("--task", default=None, help="metrics.jsonl of the 65,536-step Task seed 0 run")
    ap.add_argument("--force", action="store_true", help="overwrite an existing OUT")
    args = ap.parse_args(argv)

    def work() -> int:
        refuse_overwrite([args.out], args.force, "OUT")
        print("wrote", plot(args.out, args.curves, args.task))
        return 0

    return run_verb(PROG, work)


if __name__ == "__main__":
    sys.exit(main())
