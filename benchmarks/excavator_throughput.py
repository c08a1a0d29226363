"""Env-steps per second of the excavator at 1, 256 and 4096 parallel worlds, on one physics engine.

Each measurement jits one ``lax.scan`` of ``steps`` batched steps through
:func:`jaxprior.core.env.vec_step` (time limit and auto-reset included, as a trainer runs it) with
uniform random set-points drawn inside the scan, compiles it (compile time reported, excluded from the
rate), runs it once to warm up, then times ``repeats`` calls with ``block_until_ready`` and reports the
median.  ``physics_steps_per_s`` counts physics steps (4 per env step at the default 240 Hz / 60 Hz).
``--physics`` picks the engine (``ExcavatorConfig.physics``; default ``mjx``, the engine of the committed
``excavator_throughput_cpu2.json``); another engine's record is ``excavator_throughput_<engine>_<device>.json``.
Both engines side by side: ``benchmarks/physics_engines.py``.

Usage: ``python -m benchmarks.excavator_throughput [--worlds 1 256 4096] [--steps N] [--repeats 3] [--physics mujoco]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp


def measure(num_worlds: int, steps: int, repeats: int, frames_per_step: int, seed: int = 0, physics: str = "mjx") -> dict:
    from jaxprior.core.env import vec_reset, vec_step
    from jaxprior.envs.excavator import ExcavatorConfig, ExcavatorEnv

    env = ExcavatorEnv(ExcavatorConfig(frames_per_step=frames_per_step, physics=physics))
    vs = vec_reset(env, jax.random.PRNGKey(seed), num_worlds)

    def body(vs, key):
        a = jax.random.uniform(key, (num_worlds, env.action_size), minval=-1.0, maxval=1.0)
        vs, out = vec_step(env, vs, a, episode_length=env.episode_length)
        return vs, out.reward.mean()

    def rollout(vs, key):
        return jax.lax.scan(body, vs, jax.random.split(key, steps))

    t0 = time.perf_counter()
    compiled = jax.jit(rollout).lower(vs, jax.random.PRNGKey(seed + 1)).compile()
    compile_s = time.perf_counter() - t0
    vs, _ = jax.block_until_ready(compiled(vs, jax.random.PRNGKey(seed + 2)))  # warm-up
    times = []
    for r in range(repeats):
        t = time.perf_counter()
        vs, rew = jax.block_until_ready(compiled(vs, jax.random.PRNGKey(seed + 3 + r)))
        times.append(time.perf_counter() - t)
    wall = statistics.median(times)
    rate = num_worlds * steps / wall
    return {
        "num_worlds": num_worlds,
        "steps_per_call": steps,
        "compile_s": compile_s,
        "call_s_median": wall,
        "call_s_all": times,
        "env_steps_per_s": rate,
        "physics_steps_per_s": rate * env.n_physics,
        "sim_seconds_per_wall_second": rate * env.dt,
        "finite": bool(jnp.isfinite(rew).all()),
    }


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--worlds", type=int, nargs="+", default=[1, 256, 4096])
    p.add_argument("--steps", type=int, default=0, help="env steps per timed call (0: 2**16 / worlds, within 8..128)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames-per-step", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--physics", default="mjx", choices=("mjx", "mujoco"), help="physics engine (ExcavatorConfig.physics)")
    return p


def run(argv=None) -> dict:
    args = parser().parse_args(argv)
    if any(w < 1 for w in args.worlds) or args.repeats < 1 or args.steps < 0:
        raise SystemExit(f"excavator_throughput: worlds and repeats must be >= 1 and steps >= 0, got {vars(args)}")
    figures = {}
    for n in args.worlds:
        steps = args.steps or max(8, min(128, 2**16 // n))
        figures[str(n)] = measure(n, steps, args.repeats, args.frames_per_step, args.seed, args.physics)
        print(f"worlds={n}: {figures[str(n)]['env_steps_per_s']:.0f} env-steps/s", flush=True)
    from benchmarks.common import write_result

    write_result("excavator_throughput" if args.physics == "mjx" else f"excavator_throughput_{args.physics}", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
