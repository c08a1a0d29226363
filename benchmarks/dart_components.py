"""DART (thesis ch. 3) on one device: the cost of each compiled step and the projected time of one Atari 100k run.

Times the real functions of :class:`jaxprior.dart.agent.DartAgent` at the sizes of a preset (default
``paper``: Tables 3.6-3.8 and the IRIS schedule of ``experiments/dart.py``):

* **collection**: :meth:`DartAgent.collect_epoch` (``collect_steps`` agent steps per emulator through the
  ordered ``io_callback`` of :mod:`jaxprior.envs.atari`, tokenizer + policy inside the compiled scan);
* **tokenizer step**, **world-model step**, **imagination + actor-critic step**: each one jitted function,
  timed over ``--steps`` calls after a warm-up call (compilation reported apart), on a replay filled by
  the collection above;
* the world-model step's FLOPs (:func:`jaxprior.dart.world_model.train_step_flops`, analytic) and its
  share of the device's peak (``--peak-tflops``; default: the H100 SXM dense TF32 peak, 494.7 TFLOP/s,
  which is what JAX's default float32 matmul precision runs on; on other devices pass the figure). The timed
  world-model step also encodes its 64 x 20 frames with the tokenizer, so the share understates the GPT alone.

Projection of one run (one game, one seed) from the measured step times and the schedule:
``collect_epochs * collect_s + sum_c (epochs - start_c) * steps_c * step_s_c`` (evaluation excluded), with
the share of each part — where the time goes. It is a projection, labelled as such, not a timed run.

Usage: ``python -m benchmarks.dart_components [--preset paper|cpu] [--game Pong] [--steps 10]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

H100_TF32_DENSE_TFLOPS = 494.7


def _time(fn, state, steps: int):
    """(compile+first call s, median s per later call, last state) of ``state, _ = fn(state)``."""
    t0 = time.perf_counter()
    state, m = fn(state)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        state, m = fn(state)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), state, jax.device_get(m)


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="", help="experiments/dart.py preset (default: paper on a GPU, cpu otherwise)")
    p.add_argument("--game", default="Pong")
    p.add_argument("--steps", type=int, default=10, help="timed calls per training step kind")
    p.add_argument("--fill-epochs", type=int, default=2, help="collection epochs before the training steps are timed")
    p.add_argument("--peak-tflops", type=float, default=H100_TF32_DENSE_TFLOPS)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="key=value")
    args = p.parse_args(argv)
    if args.steps < 1 or args.fill_epochs < 1:
        raise SystemExit(f"dart_components: --steps and --fill-epochs must be >= 1, got {vars(args)}")
    from jaxprior.dart import world_model as wm
    from jaxprior.dart.agent import DartAgent
    from jaxprior.dart.experiment import build_config

    if not args.preset:
        args.preset = "cpu" if jax.devices()[0].platform == "cpu" else "paper"
    agent = DartAgent(build_config(args.preset, args.game, args.overrides))
    cfg = agent.config
    t0 = time.perf_counter()
    state = agent.init(jax.random.PRNGKey(0))
    init_s = time.perf_counter() - t0
    collect = []
    for _ in range(args.fill_epochs):
        t = time.perf_counter()
        state, _ = agent.collect_epoch(state)
        jax.block_until_ready(state.replay)
        collect.append(time.perf_counter() - t)
    steps_per_epoch = cfg.collect_steps * cfg.num_envs
    collect_s = statistics.median(collect[1:]) if len(collect) > 1 else collect[0]
    figures: dict = {"init_s": init_s, "collect_first_epoch_s": collect[0], "collect_epoch_s": collect_s,
                     "collect_env_steps_per_s": steps_per_epoch / collect_s}
    print(f"collection: {figures['collect_env_steps_per_s']:.0f} agent steps/s ({cfg.num_envs} emulators)", flush=True)

    keys = iter(jax.random.split(jax.random.PRNGKey(1), 3 * (args.steps + 1)))
    replay = state.replay

    def tok_fn(s):
        return agent.tokenizer_step(s, replay, next(keys))

    def wm_fn(s):
        return agent.world_model_step(s, state.tokenizer, replay, next(keys))

    def ac_fn(s):
        return agent.actor_critic_step(s, state.world_model.params, state.tokenizer, replay, next(keys))

    parts = {}
    for name, fn, init in (("tokenizer", tok_fn, state.tokenizer), ("world_model", wm_fn, state.world_model),
                           ("actor_critic", ac_fn, state.policy)):
        first, step_s, _, m = _time(fn, init, args.steps)
        parts[name] = {"compile_and_first_s": first, "step_s": step_s, "steps_per_s": 1.0 / step_s,
                       "finite": bool(all(np.isfinite(np.asarray(v)).all() for v in jax.tree.leaves(m)))}
        print(f"{name}: {1.0 / step_s:.2f} steps/s (first call {first:.1f} s)", flush=True)
    figures["steps"] = parts
    flops = wm.train_step_flops(cfg.world_model)
    total_flops = float(flops.get("train", flops.get("total", 0.0))) if isinstance(flops, dict) else float(flops)
    figures["world_model_flops"] = flops
    if total_flops > 0:
        achieved = total_flops / parts["world_model"]["step_s"] / 1e12
        figures["world_model_tflops"] = achieved
        figures["world_model_share_of_peak"] = achieved / args.peak_tflops
    sched = {
        "collection": cfg.collect_epochs * collect_s,
        "tokenizer": max(0, cfg.epochs - cfg.tokenizer_start) * cfg.tokenizer_steps * parts["tokenizer"]["step_s"],
        "world_model": max(0, cfg.epochs - cfg.world_model_start) * cfg.world_model_steps * parts["world_model"]["step_s"],
        "actor_critic": max(0, cfg.epochs - cfg.actor_critic_start) * cfg.actor_critic_steps * parts["actor_critic"]["step_s"],
    }
    total = sum(sched.values())
    figures["projection"] = {"seconds": sched, "total_s": total, "total_h": total / 3600.0,
                             "share": {k: v / total for k, v in sched.items()},
                             "env_steps": cfg.collect_epochs * steps_per_epoch,
                             "note": "projection from measured step times and the preset's schedule; evaluation excluded"}
    print(f"projected run: {total / 3600:.2f} h  shares {({k: round(v / total, 3) for k, v in sched.items()})}", flush=True)
    from benchmarks.common import write_result

    write_result("dart_components", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
