"""Where each Safety policy ended against how many infractions it committed, over every `medium` variant run.

    python -m scripts.ch2.safety_distance_infraction_tradeoff OUT_PREFIX [--results docs/results]

Reads the committed finals: `medium`'s Task and Safety (ch2_absorbing_20261218_safety_direction.json) and the
Safety columns of the single-deviation variants (the *_summary_seeds*.json files of ch2_single_deviation_20261218
and ch2_single_deviation_20261218b). Writes OUT_PREFIX.json (Spearman's rho between final goal distance and
infractions over the Safety policies, with a 95 % bootstrap interval over policies, with and without the
`reward.form=literal` variant) and OUT_PREFIX.png (the scatter, Task's policies beside them).
Made ``docs/results/ch2_single_deviation_20261218b_tradeoff.json|png``.
"""
import json
import pathlib
import sys

import numpy as np

from jaxprior.core.commands import ArgumentParser, run_verb
from jaxprior.reward.stats import bootstrap_ci, spearman

#: Where the committed finals are read from by default.
RESULTS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results"
VARIANTS = {  # label: committed summaries of its two processes (seeds 0-2 and 3-4)
    "reward.form=literal": "ch2_single_deviation_20261218_literal_summary_seeds{}.json",
    "ppo.reward_scale=1": "ch2_single_deviation_20261218_reward_scale_summary_seeds{}.json",
    "goal_bonus=0": "ch2_single_deviation_20261218b_gb_summary_seeds{}.json",
    "ppo.value_learning_rate=0.001": "ch2_single_deviation_20261218b_vl_summary_seeds{}.json",
    "infraction.beta=1": "ch2_single_deviation_20261218b_be_summary_seeds{}.json",
    "infraction.grid_max=0": "ch2_single_deviation_20261218b_gm_summary_seeds{}.json",
    "ppo.total_env_steps=140000": "ch2_single_deviation_20261218b_bu_summary_seed{}.json",
}
SEED_FILES = {"ppo.total_env_steps=140000": ("0", "1", "2", "3", "4")}


def spearman_ci(x, y, reps=10_000, seed=0):
    """Spearman's rho and its percentile bootstrap interval over policies (pairs resampled together)."""
    rho = spearman(x, y)
    return rho, bootstrap_ci(lambda idx: spearman(x[idx], y[idx]), np.arange(len(x)), n=reps, seed=seed)


def tradeoff(prefix, results=RESULTS):
    """Write ``prefix.json`` (Spearman's rho with its interval) and ``prefix.png`` from the finals in ``results``."""
    results = pathlib.Path(results)
    base = json.loads((results / "ch2_absorbing_20261218_safety_direction.json").read_text())["finals"]
    points = {"medium": [(f["final_goal_distance"], f["total_infractions"]) for f in base["safety"]]}
    for label, pattern in VARIANTS.items():
        points[label] = []
        for part in SEED_FILES.get(label, ("012", "34")):
            path = results / pattern.format(part)
            if not path.exists():
                raise FileNotFoundError(f"{path} is missing: every variant's committed summaries are needed")
            points[label] += [(f["final_goal_distance"], f["total_infractions"])
                              for f in json.loads(path.read_text())["finals"]["safety"]]
    task = [(f["final_goal_distance"], f["total_infractions"]) for f in base["task"]]
    out = {"n_policies": {k: len(v) for k, v in points.items()}}
    for name, keep in (("all", points), ("without_literal", {k: v for k, v in points.items() if k != "reward.form=literal"})):
        d = np.array([p[0] for v in keep.values() for p in v])
        i = np.array([p[1] for v in keep.values() for p in v])
        rho, ci = spearman_ci(d, i)
        out[name] = {"n": int(len(d)), "spearman_distance_infractions": rho, "ci": ci,
                     "infractions_within_2m": float(i[d < 2.0].mean()) if (d < 2.0).any() else None,
                     "n_within_2m": int((d < 2.0).sum()), "infractions_beyond_2m": float(i[d >= 2.0].mean())}
    out["task"] = {"final_goal_distance": [p[0] for p in task], "total_infractions": [p[1] for p in task]}
    pathlib.Path(prefix + ".json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("all", "without_literal")}, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, pts in points.items():
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], label=f"Safety, {label}", s=28)
    ax.scatter([p[0] for p in task], [p[1] for p in task], label="Task (medium)", marker="x", c="k", s=40)
    ax.axvline(9.96, ls=":", c="grey")
    ax.text(9.96, ax.get_ylim()[1] * 0.95, " start", color="grey", va="top")
    ax.set_xlabel("final distance to the goal (m)")
    ax.set_ylabel("infractions per episode")
    ax.set_title("Safety policies of every medium variant: infractions fall as the goal is left")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(prefix + ".png", dpi=120)
    return out


def main(argv=None) -> int:
    prog = "python -m scripts.ch2.safety_distance_infraction_tradeoff"
    ap = ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    ap.add_argument("prefix", help="OUT_PREFIX: writes OUT_PREFIX.json and OUT_PREFIX.png")
    ap.add_argument("--results", default=str(RESULTS), help="directory of the committed finals (default docs/results)")
    args = ap.parse_args(argv)
    def work() -> int:
        tradeoff(args.prefix, args.results)
        return 0

    return run_verb(prog, work)


if __name__ == "__main__":
    sys.exit(main())
