"""Per-epoch world-model, policy and collection curves of PixelCatch runs: ``docs/results/ch3_minatar_pixelcatch_20261225.png``.

``python -m scripts.ch3.pixelcatch_curves OUT.png A=runA.jsonl B=runB.jsonl D=runD.jsonl`` reads each run's
``metrics.jsonl`` (the committed ``ch3_minatar_pixelcatch_run*_20261225.jsonl``) and draws the world model's
reward / done losses and next-token accuracy, the policy's entropy, the imagined reward per step and the
collection return against the uniform-random policy's -0.748.
"""

from __future__ import annotations

import argparse
import json
import sys

KEYS = [("world_model/reward_loss", "WM reward loss (nats)"), ("world_model/done_loss", "WM done loss (nats)"),
        ("world_model/token_accuracy", "WM next-token accuracy"), ("actor_critic/entropy", "policy entropy (nats)"),
        ("actor_critic/reward", "imagined reward per step"), ("collect/return", "collection return")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.ch3.pixelcatch_curves", description=__doc__.split("\n")[0])
    p.add_argument("out_png")
    p.add_argument("runs", nargs="+", help="NAME=metrics.jsonl")
    args = p.parse_args(argv)
    runs = {}
    for a in args.runs:
        name, sep, path = a.partition("=")
        if not sep:
            print(f"pixelcatch_curves: expected NAME=metrics.jsonl, got {a!r}", file=sys.stderr)
            return 2
        try:
            runs[name] = [json.loads(line) for line in open(path)]
        except (OSError, ValueError) as e:
            print(f"pixelcatch_curves: cannot read {path}: {e}", file=sys.stderr)
            return 2
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    for ax, (k, title) in zip(axes.flat, KEYS):
        for name, rows in runs.items():
            ax.plot([r["step"] for r in rows if k in r], [r[k] for r in rows if k in r], marker=".", label=name)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("epoch (64 env steps each)", fontsize=8)
        if k == "collect/return":
            ax.axhline(-0.748, color="k", ls="--", lw=0.8, label="uniform random")
        if k == "actor_critic/entropy":
            ax.axhline(1.0986, color="k", ls=":", lw=0.8, label="uniform")
    axes.flat[0].legend(fontsize=7)
    axes.flat[-1].legend(fontsize=7)
    fig.suptitle("DART on PixelCatch (minatar-tiny variants, CPU): per-epoch means", fontsize=10)
    fig.savefig(args.out_png, dpi=100)
    return 0


if __name__ == "__main__":
    sys.exit(main())
