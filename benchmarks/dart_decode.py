"""DART imagination (thesis ch. 3): time per imagined step of the two world-model decode options.

``WorldModelConfig.decode`` (:mod:`jaxprior.dart.world_model`, "Decode options"): ``sequential`` (the thesis,
IRIS: K + 1 dependent GPT calls per imagined step) and ``parallel`` (parallel observation prediction, Cohen
et al. 2024: 2 calls per step). Both are timed in one process on the same device, the same random weights,
context and key, at the sizes of a preset of ``experiments/dart.py`` (``--set`` overrides its keys):

* ``with_policy``: :func:`jaxprior.dart.imagination.imagine` driven by the preset's DART policy (burn-in not
  included), as in the actor-critic step (``DartAgent.imagine``: one context frame, ``policy.horizon`` steps,
  ``policy.batch_size`` rollouts unless ``--batch``);
* ``world_model_only``: the same rollout with a policy that costs nothing (the action is read off the
  frame's first token), so the difference between the decodes is the world model's alone.

Each figure is the median over ``--repeats`` timed calls after one compiling call (compile + first call
reported apart), the variants timed in turn within each round; ``step_ms`` = call time / horizon. The weights are untrained (timing does not depend on
them). Usage::

    python -m benchmarks.dart_decode --preset cpu
    python -m benchmarks.dart_decode --preset paper --batch 2 --repeats 3      # the paper model, small batch
    python -m benchmarks.dart_decode --preset paper                            # on a GPU: batch 64

Writes ``dart_decode_<device>.json`` (``--name`` changes the first part).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import statistics
import time

import jax
import jax.numpy as jnp

DECODES = ("sequential", "parallel")


def _free_policy(carry, tokens, key):
    """A policy without a network: the action is the first token modulo 2 (carry unchanged)."""
    return (tokens[:, 0] % 2).astype(jnp.int32), carry, {}


def _interleaved(fns: dict, repeats: int) -> dict:
    """Compile + first call of every function, then ``repeats`` rounds timing each once in turn (so a change
    of the machine's load hits every variant alike): {name: (first_s, median_s, all_s)}."""
    first = {}
    for name, fn in fns.items():
        t = time.perf_counter()
        jax.block_until_ready(fn())
        first[name] = time.perf_counter() - t
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn())
            times[name].append(time.perf_counter() - t)
    return {name: (first[name], statistics.median(times[name]), times[name]) for name in fns}


def run(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="", help="experiments/dart.py preset (default: paper on a GPU, cpu otherwise)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="key=value")
    p.add_argument("--batch", type=int, default=0, help="rollouts per call (default: policy.batch_size)")
    p.add_argument("--horizon", type=int, default=0, help="imagined steps per call (default: policy.horizon)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per figure")
    p.add_argument("--decodes", nargs="+", choices=DECODES, default=list(DECODES))
    p.add_argument("--num-actions", type=int, default=6, help="action count (Pong's minimal set: 6)")
    p.add_argument("--name", default="dart_decode", help="record name (file <name>_<device>.json)")
    args = p.parse_args(argv)
    if args.repeats < 1 or args.batch < 0 or args.horizon < 0 or args.num_actions < 1:
        raise SystemExit(f"dart_decode: --repeats and --num-actions must be >= 1, --batch and --horizon >= 0, got "
                         f"{vars(args)}")
    import experiments
    from benchmarks.common import write_result
    from jaxprior.core.config import override
    from jaxprior.dart import world_model as wm
    from jaxprior.dart import imagination
    from jaxprior.dart.policy import DartPolicy

    if not args.preset:
        args.preset = "cpu" if jax.devices()[0].platform == "cpu" else "paper"
    cfg = override(experiments.get("dart", args.preset), list(args.overrides)).resolved(args.num_actions)
    pc = cfg.policy
    batch, horizon = args.batch or pc.batch_size, args.horizon or pc.horizon
    policy = DartPolicy(pc)
    k_pol, k_ctx, k_roll, k_code = jax.random.split(jax.random.key(0), 4)
    codebook = (jax.random.normal(k_code, (pc.vocab_size, pc.codebook_dim))
                if pc.token_embedding == "codebook" else None)
    pol_params = policy.init(k_pol, codebook)
    k = cfg.world_model.tokens_per_frame
    context = jax.random.randint(k_ctx, (batch, 1, k), 0, cfg.world_model.vocab_size, jnp.int32)
    no_actions = jnp.zeros((batch, 0), jnp.int32)
    mem = policy.initial_memory(batch)

    figures: dict = {"batch": batch, "horizon": horizon, "tokens_per_frame": k,
                     "seeds": "jax.random.key(0) split into policy init / context / codebook / rollout keys; "
                              "jax.random.key(1) world-model init (both decodes)",
                     "world_model": {f.name: getattr(cfg.world_model, f.name)
                                     for f in dataclasses.fields(cfg.world_model) if f.name != "decode"}}
    fns = {}
    for decode in args.decodes:
        wcfg = dataclasses.replace(cfg.world_model, decode=decode)
        wm_params = wm.init(jax.random.key(1), wcfg)

        @jax.jit
        def with_policy(wm_params, pol_params, context, key, wcfg=wcfg):
            fn = policy.policy_fn(pol_params, pc.temperature_train)
            roll = imagination.imagine(wm_params, fn, mem, context, no_actions, horizon, key, cfg.imagine_temperature,
                              cfg=wcfg)
            return roll.tokens, roll.rewards

        @jax.jit
        def world_model_only(wm_params, context, key, wcfg=wcfg):
            roll = imagination.imagine(wm_params, _free_policy, jnp.zeros((), jnp.int32), context, no_actions, horizon,
                              key, cfg.imagine_temperature, cfg=wcfg)
            return roll.tokens, roll.rewards

        fns[decode, "with_policy"] = functools.partial(with_policy, wm_params, pol_params, context, k_roll)
        fns[decode, "world_model_only"] = functools.partial(world_model_only, wm_params, context, k_roll)
    start = time.perf_counter()
    timed = _interleaved(fns, args.repeats)
    figures["timing_wall_s"] = time.perf_counter() - start
    for decode in args.decodes:
        out = {"gpt_calls_per_step": k + 1 if decode == "sequential" else 2}
        for name in ("with_policy", "world_model_only"):
            first, median, times = timed[decode, name]
            out[name] = {"compile_and_first_call_s": first, "call_s": median, "step_ms": 1e3 * median / horizon,
                         "call_s_all": times}
            print(f"{decode:10s} {name:16s}: {1e3 * median / horizon:9.2f} ms per imagined step "
                  f"(batch {batch}, {horizon} steps; compile + first call {first:.1f} s)", flush=True)
        figures[decode] = out
    if set(args.decodes) == set(DECODES):
        figures["speedup_parallel_vs_sequential"] = {
            name: figures["sequential"][name]["call_s"] / figures["parallel"][name]["call_s"]
            for name in ("with_policy", "world_model_only")}
        print(f"speed-up of parallel over sequential: {figures['speedup_parallel_vs_sequential']}", flush=True)
    write_result(args.name, vars(args), figures)
    return figures


if __name__ == "__main__":
    run()
