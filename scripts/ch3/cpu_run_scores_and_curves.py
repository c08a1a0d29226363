"""Tables, interval and learning curves of the 20-minute CPU DART runs on Boxing (docs/results/ch3_cpu20.md).

Reads the run directories of ``jaxprior dart train`` (``metrics.jsonl``, ``eval.csv``, ``eval_episodes.csv``)
and the ``--json`` lines of ``jaxprior dart random-baseline``, and writes into ``--out-dir`` (default
``docs/results``), never over an existing file:

* ``ch3_cpu20_scores.csv`` / ``ch3_cpu20_random.csv``: ``game, seed, score`` (mean test return per run);
* ``ch3_cpu20_stats.json``: the agent-minus-random difference with two 95 % intervals (a Welch t-interval over
  the per-seed means, and a percentile bootstrap over test episodes, resampled within each seed);
* ``ch3_cpu20_curves.png``: world-model loss, imagined return (the actor-critic's mean λ-return and mean
  imagined reward per step) and test return against the epoch, every seed, with the random policy's mean.

Usage: ``python -m scripts.ch3.cpu_run_scores_and_curves RUNS_DIR`` where RUNS_DIR holds ``boxing_seed<k>/`` and
``random_seed<k>.log``. For a later set of runs compared with the same random episodes:
``python -m scripts.ch3.cpu_run_scores_and_curves RUNS_DIR --prefix ch3_cpu20_grid8 --random-from
docs/results/ch3_cpu20_stats.json --title "..."`` writes ``<prefix>_scores.csv``, ``<prefix>_stats.json`` and
``<prefix>_curves.png`` (no random CSV: those episodes are already committed).
"""

from __future__ import annotations

import csv
import json
import pathlib
import sys

import numpy as np
from scipy import stats

from jaxprior.core.commands import ArgumentParser, run_verb

PROG = "python -m scripts.ch3.cpu_run_scores_and_curves"
RESULTS = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results"
GAME = "Boxing"
#: the figure title of the original runs (ch3_cpu20_curves.png); later runs pass their own with --title
TITLE = f"DART cpu preset, {GAME}, 24 epochs (3,000 env steps); 2-core CPU, shared"


def _new(out_dir: pathlib.Path, name: str) -> pathlib.Path:
    path = out_dir / name
    if path.exists():
        raise FileExistsError(f"{path} already exists; results files are never overwritten")
    return path


def _runs(root: pathlib.Path):
    runs = {}
    for d in sorted(root.glob("boxing_seed*")):
        if not (d / "eval_episodes.csv").is_file():
            continue  # a run that did not finish
        seed = int(d.name.removeprefix("boxing_seed"))
        rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines() if line.strip()]
        with open(d / "eval_episodes.csv") as f:
            episodes = [float(r["return"]) for r in csv.DictReader(f)]
        runs[seed] = {"metrics": rows, "episodes": np.asarray(episodes)}
    return runs


def _random(root: pathlib.Path):
    out = {}
    for log in sorted(root.glob("random_seed*.log")):
        last = log.read_text().strip().splitlines()[-1]
        summary = json.loads(last)
        out[int(summary["seed"])] = np.asarray(summary["returns"], np.float64)
    return out


def _write_scores(path: pathlib.Path, scores: dict[int, np.ndarray]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["game", "seed", "score"])
        for seed, eps in sorted(scores.items()):
            w.writerow([GAME, seed, repr(float(eps.mean()))])


def _welch(a: np.ndarray, b: np.ndarray, level: float = 0.95):
    """Welch t-interval of mean(a) - mean(b) (a, b: per-seed means)."""
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    t = stats.t.ppf(0.5 + level / 2, df)
    d = a.mean() - b.mean()
    return float(d), float(d - t * se), float(d + t * se), float(df)


def _bootstrap(agent: dict[int, np.ndarray], rand: dict[int, np.ndarray], reps: int = 20_000, level: float = 0.95,
               seed: int = 0):
    """Percentile bootstrap of (mean over seeds of the agent's episode means) - (same for random), episodes
    resampled with replacement within each seed."""
    rng = np.random.default_rng(seed)

    def draws(groups):
        return np.mean([rng.choice(g, size=(reps, g.size), replace=True).mean(1) for g in groups.values()], axis=0)

    diff = draws(agent) - draws(rand)
    lo, hi = np.percentile(diff, [50 * (1 - level), 50 * (1 + level)])
    point = np.mean([g.mean() for g in agent.values()]) - np.mean([g.mean() for g in rand.values()])
    return float(point), float(lo), float(hi), float((diff <= 0).mean())


def _plot(runs, rand_mean: float, path: pathlib.Path, suptitle: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13, 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 4)
    panels = [("world_model/loss", "world-model loss (mean per epoch)"),
              ("actor_critic/lambda_return", "imagined λ-return (mean)"),
              ("actor_critic/reward", "imagined reward per step (mean)")]
    for seed, run in sorted(runs.items()):
        rows = run["metrics"]
        for ax, (key, title) in zip(axes, panels):
            pts = [(r["step"], r[key]) for r in rows if key in r]
            if pts:
                ax.plot(*zip(*pts), marker=".", label=f"seed {seed}")
            ax.set_title(title, fontsize=9)
        ev = [(r["step"], r["eval/return"]) for r in rows if "eval/return" in r]
        ev.append((rows[-1]["step"], float(run["episodes"].mean())))
        axes[3].plot(*zip(*ev), marker="o", label=f"seed {seed}")
    axes[3].axhline(rand_mean, color="k", ls="--", lw=1, label="uniform random")
    axes[3].set_title("test return (8 episodes, 108k-frame cap)", fontsize=9)
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[3].legend(fontsize=7)
    fig.suptitle(suptitle, fontsize=10)
    fig.savefig(path, dpi=110, format="png")


def analyse(root: str, prefix: str = "ch3_cpu20", random_from: str | None = None,
            title: str = TITLE, out_dir=RESULTS) -> dict:
    """Write the scores, the stats and the curves of the runs under ``root`` into ``out_dir``."""
    root, out_dir = pathlib.Path(root), pathlib.Path(out_dir)
    runs = _runs(root)
    if random_from:
        earlier = json.loads(pathlib.Path(random_from).read_text())
        rand = {int(s): np.asarray(g, np.float64) for s, g in earlier["random_episodes"].items()}
    else:
        rand = _random(root)
    if not runs or not rand:
        raise FileNotFoundError(f"{root}: expected finished boxing_seed<k>/ runs and random_seed<k>.log files")
    agent = {s: r["episodes"] for s, r in runs.items()}
    _write_scores(_new(out_dir, f"{prefix}_scores.csv"), agent)
    if not random_from:
        _write_scores(_new(out_dir, f"{prefix}_random.csv"), rand)
    a = np.asarray([g.mean() for g in agent.values()])
    b = np.asarray([g.mean() for g in rand.values()])
    out = {"agent_seed_means": a.tolist(), "random_seed_means": b.tolist(),
           "agent_episodes": {s: g.tolist() for s, g in agent.items()},
           "random_episodes": {s: g.tolist() for s, g in rand.items()},
           "agent_mean": float(a.mean()), "random_mean": float(b.mean())}
    if random_from:
        out["random_episodes_from"] = pathlib.Path(random_from).name
    if a.size > 1 and b.size > 1:
        d, lo, hi, df = _welch(a, b)
        out["welch_t_over_seeds"] = {"diff": d, "lo": lo, "hi": hi, "df": df}
    d, lo, hi, p = _bootstrap(agent, rand)
    out["bootstrap_over_episodes"] = {"diff": d, "lo": lo, "hi": hi, "reps": 20_000, "frac_diff_le_0": p}
    _new(out_dir, f"{prefix}_stats.json").write_text(json.dumps(out, indent=1) + "\n")
    _plot(runs, float(b.mean()), _new(out_dir, f"{prefix}_curves.png"), title)
    print(json.dumps({k: v for k, v in out.items() if not k.endswith("episodes")}, indent=1))
    return out


def main(argv=None) -> int:
    ap = ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    ap.add_argument("runs_dir", help="holds boxing_seed<k>/ runs and random_seed<k>.log files")
    ap.add_argument("--prefix", default="ch3_cpu20", help="name prefix of the files written")
    ap.add_argument("--random-from", help="an earlier *_stats.json whose random episodes to compare against")
    ap.add_argument("--title", default=TITLE, help="the figure's title")
    ap.add_argument("--out-dir", default=str(RESULTS), help="where the files are written (default docs/results)")
    args = ap.parse_args(argv)
    return run_verb(PROG, lambda: analyse(args.runs_dir, args.prefix, args.random_from, args.title, args.out_dir)
                    and 0 or 0)


if __name__ == "__main__":
    sys.exit(main())
