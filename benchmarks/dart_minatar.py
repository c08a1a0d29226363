"""DART on a JAX-native MinAtar game (issue #37): collection env-steps/s and whole compiled epochs.

At a preset of ``experiments/dart.py`` (default ``minatar``; ``key=value`` overrides its keys), one process:

* ``env_only``: the game alone, ``num_envs`` worlds under a uniform-random policy through
  :class:`jaxprior.dart.jax_env.JaxPixelBatch` (auto-reset included), one compiled ``lax.scan`` of
  ``collect_steps`` steps: env steps/s;
* ``collection``: DART's own collection (:meth:`DartAgent.collect`: tokenize the frame, one policy step with MEM,
  the env step; no host callback) over the same steps: env steps/s;
* ``epoch``: one whole compiled epoch (:meth:`DartAgent.run_epochs` with every phase active: collection,
  tokenizer, world-model and actor-critic updates with imagination): seconds per epoch.

Each figure is the median of ``--repeats`` calls after one compiling call. The imagined steps/s of the two decode
options are ``benchmarks/dart_decode.py --preset minatar`` (it times imagination alone). Usage::

    python -m benchmarks.dart_minatar --repeats 3
    python -m benchmarks.dart_minatar game=MinAtar-Freeway

Writes ``dart_minatar_<device>.json`` (``--name`` changes the first part).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp


def _timed(fn, repeats):
    t = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), times


def main(argv=None) -> int:
    from benchmarks.common import write_result
    from experiments import dart as presets
    from jaxprior.core.config import ConfigError, override
    from jaxprior.dart.agent import CollectCarry, DartAgent

    p = argparse.ArgumentParser(prog="python -m benchmarks.dart_minatar", description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="minatar")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--name", default="dart_minatar")
    p.add_argument("overrides", nargs="*")
    args = p.parse_args(argv)
    if args.repeats < 1 or args.preset not in presets.PRESETS:
        print(f"dart_minatar: expected --repeats >= 1 and --preset in {sorted(presets.PRESETS)}", file=sys.stderr)
        return 2
    try:
        cfg = override(presets.PRESETS[args.preset](), list(args.overrides))
    except (ConfigError, ValueError) as e:
        print(f"dart_minatar: {e}", file=sys.stderr)
        return 2
    if not cfg.jax_native:
        print(f"dart_minatar: expected a JAX-native game, got {cfg.game}", file=sys.stderr)
        return 2
    # every phase active from the first epoch, one epoch per call
    cfg = dataclasses.replace(cfg, tokenizer_start=0, world_model_start=0, actor_critic_start=0, tensorboard=False)
    agent = DartAgent(cfg)
    c = agent.config
    state = agent.init(jax.random.PRNGKey(0))
    n_steps = c.collect_steps * c.num_envs
    batch = agent.env

    @jax.jit
    def env_only(env_state, key):
        def body(s, k):
            a = jax.random.randint(k, (c.num_envs,), 0, batch.action_size)
            return batch.step(s, a), None

        return jax.lax.scan(body, env_state, jax.random.split(key, c.collect_steps))[0]

    figures = {}
    first, med, times = _timed(lambda: env_only(state.env, jax.random.PRNGKey(1)), args.repeats)
    figures["env_only"] = {"compile_and_first_call_s": first, "call_s": med, "calls_s": times,
                           "env_steps_per_s": n_steps / med}
    carry = CollectCarry(state.env, state.mem, jax.random.PRNGKey(2))
    first, med, times = _timed(lambda: agent.collect(state.tokenizer, state.policy.params, carry), args.repeats)
    figures["collection"] = {"compile_and_first_call_s": first, "call_s": med, "calls_s": times,
                             "env_steps_per_s": n_steps / med}
    # fill the replay once so the training phases sample real frames
    state, _ = agent.collect_epoch(state)
    first, med, times = _timed(lambda: agent._run_epochs(state, 1), args.repeats)
    figures["epoch"] = {"compile_and_first_call_s": first, "epoch_s": med, "calls_s": times,
                        "updates": {"tokenizer": c.tokenizer_steps, "world_model": c.world_model_steps,
                                    "actor_critic": c.actor_critic_steps},
                        "env_steps_per_epoch": n_steps}
    figures["load_average"] = os.getloadavg()
    for k, v in figures.items():
        print(k, v)
    write_result(args.name, {"preset": args.preset, "overrides": args.overrides, "game": c.game,
                             "num_envs": c.num_envs, "collect_steps": c.collect_steps,
                             "decode": c.world_model.decode}, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
