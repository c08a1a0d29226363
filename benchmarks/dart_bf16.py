"""DART's bfloat16 switch against float32 on the same run: the training losses step by step (issue #38.2).

The switch is the three compute dtypes ``tokenizer.dtype``, ``world_model.dtype`` and ``policy.dtype``
(``bfloat16``; parameters, optimiser state, latents, quantisation, softmax / LayerNorm statistics and every
loss stay float32: the master weights are float32, so no loss scaling is needed — bf16 has float32's
exponent range). This benchmark builds two agents from one preset (default ``cpu``), one per dtype, collects
one epoch with the first, and from that same state and replay trains the tokenizer, then the world model on
the token cache, then the actor-critic, ``--steps`` steps each with the same keys in both; both start from
identical float32 weights (the initialisers do not depend on the compute dtype). Reported per component:
the float32 and bfloat16 loss of every step and the relative difference ``|L_bf16 - L_f32| / |L_f32|`` at the
first step (same weights and batch: precision alone), at its largest over the run and of the run's mean loss;
the first-step and run-mean differences are checked against ``--tolerance``. The actor-critic loss is a sum of
signed terms near zero on imagined rollouts that are sampled (they diverge with the world model's logits), so
its relative figures are reported, not meaningful step by step.

Usage: ``python -m benchmarks.dart_bf16 [--preset cpu] [--steps 20] [--tolerance 0.05] [--set key=value ...]``.
"""

from __future__ import annotations

import argparse

import numpy as np

BF16 = ("tokenizer.dtype=bfloat16", "world_model.dtype=bfloat16", "policy.dtype=bfloat16")
LOSS = {"tokenizer": "total", "world_model": "loss", "actor_critic": "loss"}


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="cpu")
    p.add_argument("--game", default="Pong")
    p.add_argument("--steps", type=int, default=20, help="training steps per component")
    p.add_argument("--tolerance", type=float, default=0.05, help="largest relative loss difference accepted")
    p.add_argument("--set", dest="overrides", action="append", default=["collect_steps=100"], metavar="key=value")
    args = p.parse_args(argv)
    if args.steps < 1 or args.tolerance <= 0:
        raise SystemExit(f"dart_bf16: --steps must be >= 1 and --tolerance > 0, got {args.steps}, {args.tolerance}")
    import jax

    import experiments
    from jaxprior.core.config import override
    from jaxprior.dart.agent import DartAgent

    base = [f"game={args.game}"] + list(args.overrides)
    agents = {"float32": DartAgent(override(experiments.get("dart", args.preset), base)),
              "bfloat16": DartAgent(override(experiments.get("dart", args.preset), base + list(BF16)))}
    state = agents["float32"].init(jax.random.PRNGKey(0))
    state, _ = agents["float32"].collect_epoch(state)
    replay = state.replay
    keys = jax.random.split(jax.random.PRNGKey(1), 3 * args.steps)
    losses: dict = {c: {} for c in LOSS}
    for dt, agent in agents.items():
        tok, wms, pol = state.tokenizer, state.world_model, state.policy
        ks = iter(keys)
        hist = {c: [] for c in LOSS}
        for _ in range(args.steps):
            tok, m = agent.tokenizer_step(tok, replay, next(ks))
            hist["tokenizer"].append(m)
        cache = agent.encode_replay(tok, replay)
        for _ in range(args.steps):
            wms, m = agent.world_model_step_cached(wms, cache, replay, next(ks))
            hist["world_model"].append(m)
        for _ in range(args.steps):
            pol, m = agent.actor_critic_step_cached(pol, wms.params, cache, replay, next(ks))
            hist["actor_critic"].append(m)
        for c, h in hist.items():
            losses[c][dt] = [float(x[LOSS[c]]) for x in jax.device_get(h)]
        print(f"{dt}: " + ", ".join(f"{c} {np.mean(v[dt]):.4f}" for c, v in losses.items()), flush=True)
    figures: dict = {"tolerance": args.tolerance, "components": {}}
    ok = True
    for c, v in losses.items():
        f, b = np.asarray(v["float32"]), np.asarray(v["bfloat16"])
        rel = np.abs(b - f) / np.maximum(np.abs(f), 1e-8)
        mean_rel = float(abs(b.mean() - f.mean()) / max(abs(f.mean()), 1e-8))
        # the first step sees the same weights and batch in both: its difference is precision alone; later
        # steps follow diverging weights (and, for the actor-critic, differently sampled imagined rollouts)
        within = bool(np.isfinite(b).all() and rel[0] <= args.tolerance and mean_rel <= args.tolerance)
        ok &= within
        figures["components"][c] = {"loss_key": LOSS[c], "float32": f.tolist(), "bfloat16": b.tolist(),
                                    "first_step_rel_diff": float(rel[0]), "max_rel_diff": float(rel.max()),
                                    "mean_loss_rel_diff": mean_rel,
                                    "within_tolerance": within}
        print(f"{c}: relative difference first step {rel[0]:.4f}, largest {rel.max():.4f}, of the run's mean {mean_rel:.4f} "
              f"({'within' if within else 'OUTSIDE'} {args.tolerance})", flush=True)
    figures["all_within_tolerance"] = ok
    from benchmarks.common import write_result

    write_result("dart_bf16", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
