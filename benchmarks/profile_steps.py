"""Profile the compiled steps that dominate the chapter 3 and 4 benchmarks: device time by named scope.

* ``stride``: one compiled chunk of ``--updates`` PPO iterations of the STRIDE humanoid at the throughput
  benchmark's sizes (``benchmarks/stride_humanoid.py``; preset ``paper``, ``--num-envs`` worlds), for the
  trainers ``--trainers`` (``stride``: PPO + AMP with the STRIDE network, the ``ours_amp`` of the
  throughput benchmark; ``amp_mlp``: PPO + AMP with the MLP policy; ``plain``: PPO alone). Scopes:
  rollout (policy / env step / hook reward), GAE, SGD epochs, the STRIDE codebook EMA, the discriminator update.
* ``dart``: the imagination + actor-critic step of :class:`~jaxprior.dart.agent.DartAgent` at a preset's
  sizes (default ``paper``), on a replay filled by two collection epochs, for each ``--dart-variant``
  (``name:key=value,key=value`` config overrides, e.g. ``bf16:world_model.dtype=bfloat16,policy.dtype=bfloat16``;
  ``base`` = the preset). Scopes: context tokens, burn-in, imagination (refresh / policy / action token /
  observation tokens), actor-critic loss and optimiser.

Every figure comes from :mod:`benchmarks.profile_trace` (wall time per call outside the profiler, device
time by scope inside it) and is written to one JSON record, ``profile_steps_<device>.json``.

Usage::

    python -m benchmarks.profile_steps --what stride --num-envs 4096 --trainers stride plain
    python -m benchmarks.profile_steps --what dart --dart-variant base --dart-variant bf16:world_model.dtype=bfloat16
"""

from __future__ import annotations

import argparse
import os
import time

import jax

from benchmarks import profile_trace


def _log(msg: str) -> None:
    print(f"[profile_steps {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run_stride(args, out_dir: str) -> dict:
    from benchmarks import stride_humanoid
    from jaxprior.core.ppo import make_train
    from jaxprior.stride import curriculum

    base = stride_humanoid.preset(args.preset or ("paper" if jax.devices()[0].platform != "cpu" else "cpu"))
    ns = argparse.Namespace(num_envs=args.num_envs, unroll=base.ppo.rollout_length,
                            minibatches=base.ppo.num_minibatches, epochs=base.ppo.update_epochs,
                            hidden=list(base.ppo.policy_hidden), updates_per_chunk=args.updates,
                            episode_length=base.ppo.episode_length, behaviour=base.behaviours[0], updates=args.updates)
    cfg = stride_humanoid.bench_config(ns, base)
    setup = curriculum.CurriculumSetup(cfg)
    name = cfg.behaviours[0]
    out = {"num_envs": args.num_envs, "updates_per_call": args.updates,
           "env_steps_per_call": args.updates * cfg.ppo.num_envs * cfg.ppo.rollout_length}
    for trainer in args.trainers:
        if trainer == "stride":
            ppo = setup.ppo("stride", 0, name)
        elif trainer == "amp_mlp":
            ppo = setup.ppo("amp_scratch", 0, name)
        else:
            ppo = make_train(setup.ppo_config, setup.env(name))
        state = jax.block_until_ready(jax.jit(ppo.init)(jax.random.PRNGKey(0)))
        t = time.perf_counter()
        compiled = jax.jit(lambda s, ppo=ppo: ppo.chunk(s, args.updates)).lower(state).compile()
        compile_s = time.perf_counter() - t
        _log(f"stride/{trainer}: compiled in {compile_s:.1f} s")

        def call(compiled=compiled, state=state):
            jax.block_until_ready(compiled(state))

        s = profile_trace.profile(f"stride_{trainer}", compiled, call, args.calls, out_dir, profile_trace.PPO_SCOPES)
        s["compile_s"] = compile_s
        s["env_steps_per_s"] = out["env_steps_per_call"] / s["wall_s_per_call"]
        profile_trace.print_summary(f"stride/{trainer} ({s['env_steps_per_s']:.0f} env-steps/s)", s)
        out[trainer] = s
    return out


def run_dart(args, out_dir: str) -> dict:
    from jaxprior.dart.agent import DartAgent
    import experiments
    from jaxprior.core.config import override

    def build_config(preset, game, overrides):  # what `jaxprior dart train --preset P --game G` runs
        return override(experiments.get("dart", preset), ([f"game={game}"] if game else []) + list(overrides))

    preset = args.preset or ("paper" if jax.devices()[0].platform != "cpu" else "cpu")
    agent = DartAgent(build_config(preset, args.game, args.dart_set))
    state = agent.init(jax.random.PRNGKey(0))
    for _ in range(2):
        state, _ = agent.collect_epoch(state)
    jax.block_until_ready(state.replay)
    out = {"preset": preset, "game": args.game}
    for spec in args.dart_variant:
        label, _, sets = spec.partition(":")
        overrides = list(args.dart_set) + [x for x in sets.split(",") if x]
        var = agent if not overrides else DartAgent(build_config(preset, args.game, overrides))
        if var.config.token_cache != "never":  # as train_epoch runs it at the paper sizes: tokens from the cache
            fn = var.actor_critic_step_cached
            tokens = var.encode_replay(state.tokenizer, state.replay)
            a = (state.policy, state.world_model.params, tokens, state.replay, jax.random.PRNGKey(3))
        else:
            fn = var.actor_critic_step
            a = (state.policy, state.world_model.params, state.tokenizer, state.replay, jax.random.PRNGKey(3))
        t = time.perf_counter()
        compiled = fn.lower(*a).compile()
        compile_s = time.perf_counter() - t
        _log(f"dart/{label}: compiled in {compile_s:.1f} s ({overrides})")

        def call(compiled=compiled, a=a):
            jax.block_until_ready(compiled(*a))

        s = profile_trace.profile(f"dart_{label}", compiled, call, args.calls, out_dir, profile_trace.DART_SCOPES)
        s["compile_s"] = compile_s
        s["overrides"] = overrides
        profile_trace.print_summary(f"dart/{label} actor-critic step", s)
        out[label] = s
    return out


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--what", nargs="+", choices=("stride", "dart"), default=["stride", "dart"])
    p.add_argument("--preset", default="", help="default: paper on a GPU, cpu otherwise")
    p.add_argument("--calls", type=int, default=3, help="timed calls (and traced calls) per variant")
    p.add_argument("--num-envs", type=int, default=None, help="stride: worlds (default 4096 on a GPU, 16 on CPU)")
    p.add_argument("--updates", type=int, default=2, help="stride: PPO iterations per compiled call")
    p.add_argument("--trainers", nargs="+", choices=("stride", "amp_mlp", "plain"), default=["stride", "amp_mlp", "plain"])
    p.add_argument("--game", default="Pong")
    p.add_argument("--dart-variant", action="append", default=[], metavar="NAME[:key=value,...]")
    p.add_argument("--dart-set", action="append", default=[], metavar="key=value", help="dart: overrides for every variant")
    args = p.parse_args(argv)
    if args.num_envs is None:
        args.num_envs = 4096 if jax.devices()[0].platform != "cpu" else 16
    if not args.dart_variant:
        args.dart_variant = ["base"]
    out_dir = os.environ.get("JAXPRIOR_BENCH_OUT") or "/tmp/jaxprior_profile"
    os.makedirs(out_dir, exist_ok=True)
    figures = {}
    if "stride" in args.what:
        figures["stride"] = run_stride(args, out_dir)
    if "dart" in args.what:
        figures["dart"] = run_dart(args, out_dir)
    from benchmarks.common import write_result

    write_result("profile_steps", vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
