"""Data-parallel scaling over the devices of one host: throughput on 1, 2, 4, 8 devices against one device.

Every trainer builds its mesh from its ``num_devices`` key (:func:`jaxprior.core.parallel.mesh_for`; what is
split is in ``docs/multi_device.md``). For each device count ``n`` in ``--devices`` (default: 1, 2, 4, 8,
those visible) this builds the trainer afresh with ``num_devices=n``, runs one warm-up call (compilation
excluded from the figures, reported apart) and times ``--chunks`` further calls:

* ``stride``: one STRIDE behaviour's compiled PPO + AMP chunk on the MJX humanoid task env, the very PPO
  object ``CurriculumSetup.ppo("stride", 0, behaviour)`` builds for :func:`jaxprior.stride.curriculum.run_curriculum`
  (STRIDE network of behaviour 1, AMP discriminator update): env-steps/s;
* ``excavator``: the core PPO on the MJX excavator with the reward experiment's PPO sizes
  (``experiments/reward.py``) and without a reward prior (the Task setting of Table 2.6; the prior hook needs
  fitted priors and adds little per step, ``benchmarks/results/reward_chapter_cpu2.json``): env-steps/s;
* ``dart``: DART's world-model step and imagination + actor-critic step (token-cache variants, as the
  presets train at paper size) on a replay filled with ``--dart-fill`` random frames (collection, one
  emulator on the first device, is not split and not timed): median ms per step.

Scaling: ``--scaling strong`` (default) keeps the global batch (worlds, DART batch sizes) fixed, so the
ideal is ``n`` times the one-device rate; ``--scaling weak`` multiplies the worlds and the DART batch sizes
by ``n`` (per-device work fixed), the ideal again ``n`` times the one-device rate. Efficiency =
rate(n) / (n × rate(1)) (for DART with times: t(1) / (n × t(n)) strong, t(1) / t(n) weak).

On forced CPU devices (``XLA_FLAGS=--xla_force_host_platform_device_count=N JAX_PLATFORMS=cpu``) the virtual
devices share the host's cores, so the figures show the mechanism works, not a speed-up.

Usage::

    XLA_FLAGS=--xla_force_host_platform_device_count=2 JAX_PLATFORMS=cpu python -m benchmarks.scaling  # tiny on CPU
    python -m benchmarks.run scaling -- --sections stride --scaling weak --stride-envs 4096   # on 8 GPUs
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time

import jax
import numpy as np

SECTIONS = ("stride", "excavator", "dart")


def _log(msg: str) -> None:
    print(f"[scaling {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _timed_chunks(ppo, state, chunks: int) -> dict:
    """Warm-up chunk (compiles), then ``chunks`` timed chunks of ``updates_per_chunk`` PPO iterations."""
    n = ppo.config.updates_per_chunk
    t0 = time.perf_counter()
    state, m = ppo.chunk(state, n)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    times = []
    for _ in range(chunks):
        t = time.perf_counter()
        state, m = ppo.chunk(state, n)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
    steps = n * ppo.config.batch_size
    leaf = state.worlds.obs
    return {"compile_and_first_chunk_s": first, "chunk_s": times, "env_steps_per_chunk": steps,
            "env_steps_per_s": steps * len(times) / sum(times),
            "world_shard_rows": sorted({int(s.data.shape[0]) for s in leaf.addressable_shards}),
            "finite": bool(all(np.isfinite(np.asarray(v)).all() for v in jax.device_get(m).values()))}


def _worlds(args, n: int, base: int) -> int:
    return base * n if args.scaling == "weak" else base


def bench_stride(args, n: int) -> dict:
    from experiments.stride import PRESETS
    from jaxprior.stride import curriculum

    base = PRESETS[args.stride_preset]()
    ppo_cfg = dataclasses.replace(base.ppo, num_envs=_worlds(args, n, args.stride_envs), rollout_length=args.unroll,
                                  updates_per_chunk=args.updates_per_chunk,
                                  num_minibatches=args.minibatches or base.ppo.num_minibatches)
    cfg = dataclasses.replace(base, behaviours=base.behaviours[:1], num_devices=n, ppo=ppo_cfg)
    setup = curriculum.CurriculumSetup(cfg)
    ppo = setup.ppo("stride", 0, cfg.behaviours[0])
    state = jax.block_until_ready(setup.init_state(ppo, jax.random.PRNGKey(args.seed)))
    out = _timed_chunks(ppo, state, args.chunks)
    out["num_envs"] = ppo_cfg.num_envs
    return out


def bench_excavator(args, n: int) -> dict:
    from experiments.reward import PRESETS
    from jaxprior.core import parallel
    from jaxprior.core.ppo import make_train
    from jaxprior.envs.excavator.env import ExcavatorEnv

    base = PRESETS[args.excavator_preset]().ppo
    ppo_cfg = dataclasses.replace(base, num_envs=_worlds(args, n, args.excavator_envs), rollout_length=args.unroll,
                                  updates_per_chunk=args.updates_per_chunk,
                                  num_minibatches=args.minibatches or base.num_minibatches)
    mesh = parallel.mesh_for(n)
    ppo = make_train(ppo_cfg, ExcavatorEnv(), mesh=mesh)
    key = jax.random.PRNGKey(args.seed)
    state = jax.jit(ppo.init)(key) if mesh is None else parallel.init_sharded(ppo.init, key, mesh)
    out = _timed_chunks(ppo, jax.block_until_ready(state), args.chunks)
    out["num_envs"] = ppo_cfg.num_envs
    return out


def bench_dart(args, n: int) -> dict:
    import experiments
    from jaxprior.core.config import override
    from jaxprior.dart.agent import DartAgent

    cfg = override(experiments.get("dart", args.dart_preset), list(args.dart_set) + [f"num_devices={n}"])
    if args.scaling == "weak":
        cfg = dataclasses.replace(
            cfg, world_model=dataclasses.replace(cfg.world_model, batch_size=cfg.world_model.batch_size * n),
            policy=dataclasses.replace(cfg.policy, batch_size=cfg.policy.batch_size * n))
    agent = DartAgent(cfg)
    cfg = agent.config
    state = agent.init(jax.random.PRNGKey(args.seed))
    rng = np.random.default_rng(args.seed)
    t, e = args.dart_fill, cfg.num_envs
    traj = dict(obs=rng.integers(0, 256, (t, e, 64, 64, 3), dtype=np.uint8),
                action=rng.integers(0, agent.num_actions, (t, e)).astype(np.int32),
                reward=rng.choice(np.asarray([-1.0, 0.0, 1.0], np.float32), (t, e)),
                terminated=rng.random((t, e)) < 0.01, truncated=np.zeros((t, e), bool))
    replay = jax.block_until_ready(agent._add(state.replay, traj))
    cache = jax.block_until_ready(agent.encode_replay(state.tokenizer, replay))
    keys = iter(jax.random.split(jax.random.PRNGKey(args.seed + 1), 2 * (args.chunks + 1)))
    out = {"world_model_batch": cfg.world_model.batch_size, "actor_critic_batch": cfg.policy.batch_size,
           "horizon": cfg.policy.horizon, "replay_frames": t * e}
    parts = {"world_model": (agent.world_model_step_cached, state.world_model, lambda s: (s, cache, replay)),
             "imagination_actor_critic": (agent.actor_critic_step_cached, state.policy,
                                          lambda s: (s, state.world_model.params, cache, replay))}
    for name, (step, s, args_of) in parts.items():
        t0 = time.perf_counter()
        s, m = step(*args_of(s), next(keys))
        jax.block_until_ready(m)
        first = time.perf_counter() - t0
        times = []
        for _ in range(args.chunks):
            t1 = time.perf_counter()
            s, m = step(*args_of(s), next(keys))
            jax.block_until_ready(m)
            times.append(time.perf_counter() - t1)
        out[name] = {"compile_and_first_s": first, "step_s": times, "median_ms": 1e3 * statistics.median(times),
                     "finite": bool(all(np.isfinite(float(v)) for v in jax.device_get(m).values()))}
    return out


def efficiencies(rows: dict, section: str, scaling: str) -> dict:
    """Scaling efficiency of each device count against one device (module docstring)."""
    one = rows.get(1)
    if one is None:
        return {}
    eff = {}
    for n, row in rows.items():
        if section == "dart":
            eff[n] = {}
            for part in ("world_model", "imagination_actor_critic"):
                t1, tn = one[part]["median_ms"], row[part]["median_ms"]
                speedup = t1 / tn if scaling == "strong" else n * t1 / tn
                eff[n][part] = {"speedup": speedup, "efficiency": speedup / n}
        else:
            speedup = row["env_steps_per_s"] / one["env_steps_per_s"]
            eff[n] = {"speedup": speedup, "efficiency": speedup / n}
    return eff


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    p.add_argument("--devices", type=int, nargs="+", default=None,
                   help="device counts (default: 1, 2, 4, 8, those visible)")
    p.add_argument("--scaling", choices=("strong", "weak"), default="strong")
    p.add_argument("--tiny", action=argparse.BooleanOptionalAction, default=None,
                   help="the smallest sizes that run every section (default: on when the devices are CPUs)")
    p.add_argument("--chunks", type=int, default=5, help="timed calls after the warm-up call")
    p.add_argument("--updates-per-chunk", type=int, default=4)
    p.add_argument("--unroll", type=int, default=32)
    p.add_argument("--minibatches", type=int, default=None, help="default: the preset's")
    p.add_argument("--stride-preset", default="paper")
    p.add_argument("--stride-envs", type=int, default=4096, help="worlds (per device with --scaling weak)")
    p.add_argument("--excavator-preset", default="paper")
    p.add_argument("--excavator-envs", type=int, default=4096, help="worlds (per device with --scaling weak)")
    p.add_argument("--dart-preset", default="paper")
    p.add_argument("--dart-set", action="append", default=[], metavar="key=value", help="DART config overrides")
    p.add_argument("--dart-fill", type=int, default=2000, help="random frames put into the replay per emulator")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--note", default="", help="free text stored in the record (e.g. what else ran on the machine)")
    return p


def tiny(args) -> None:
    """``--tiny``: CPU sizes (cpu presets, 16 worlds, unroll 8, 2 updates per chunk, small DART batches)."""
    args.stride_preset = args.excavator_preset = args.dart_preset = "cpu"
    args.stride_envs = args.excavator_envs = 16
    args.unroll, args.updates_per_chunk, args.minibatches = 8, 2, 2
    args.chunks = min(args.chunks, 3)
    args.dart_fill = 64
    args.dart_set = ["world_model.batch_size=4", "policy.batch_size=4", "policy.horizon=4", "policy.burn_in=4",
                     *args.dart_set]


def run(argv=None) -> dict:
    from benchmarks.common import write_result

    args = parser().parse_args(argv)
    if args.tiny is None:
        args.tiny = jax.devices()[0].platform == "cpu"
    if args.tiny:
        tiny(args)
    visible = jax.device_count()
    devices = args.devices or [n for n in (1, 2, 4, 8) if n <= visible]
    bad = [n for n in devices if not 1 <= n <= visible]
    if bad:
        raise SystemExit(f"scaling: --devices must be in 1..{visible} (the devices visible), got {bad}")
    if args.chunks < 1:
        raise SystemExit(f"scaling: --chunks must be >= 1, got {args.chunks}")
    bench = {"stride": bench_stride, "excavator": bench_excavator, "dart": bench_dart}
    figures: dict = {"devices": devices, "visible_devices": visible, "scaling": args.scaling, "note": args.note,
                     "command": " ".join(["python -m benchmarks.scaling", *(argv if argv is not None else sys.argv[1:])]),
                     "env": {k: os.environ[k] for k in ("XLA_FLAGS", "JAX_PLATFORMS", "NCCL_NVLS_ENABLE")
                             if k in os.environ}}
    t_all = time.perf_counter()
    for section in args.sections:
        rows = {}
        for n in devices:
            _log(f"{section}: {n} device(s)")
            t = time.perf_counter()
            rows[n] = bench[section](args, n)
            rows[n]["wall_s"] = time.perf_counter() - t
            rate = (f"{rows[n]['env_steps_per_s']:.0f} env-steps/s" if section != "dart" else
                    f"world model {rows[n]['world_model']['median_ms']:.1f} ms, imagination + actor-critic "
                    f"{rows[n]['imagination_actor_critic']['median_ms']:.1f} ms")
            _log(f"{section}: {n} device(s): {rate} ({rows[n]['wall_s']:.0f} s)")
        figures[section] = {"per_devices": rows, "vs_one_device": efficiencies(rows, section, args.scaling)}
    figures["wall_s"] = time.perf_counter() - t_all
    name = "scaling" + ("_tiny" if args.tiny else "") + ("_weak" if args.scaling == "weak" else "")
    if jax.devices()[0].platform == "cpu" and visible > 1:
        name += f"_forced{visible}"  # virtual CPU devices (XLA_FLAGS=--xla_force_host_platform_device_count)
    path = write_result(name, vars(args), figures)
    _log(f"wrote {path}")
    return figures


if __name__ == "__main__":
    run()
