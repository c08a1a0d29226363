"""MuJoCo's C engine against MJX, side by side in one process: physics alone and full training, both envs.

Per engine (``physics=mujoco`` / ``physics=mjx``, jaxprior/envs/cphysics.py), on the same device and process:

* **excavator physics**: :func:`jaxprior.core.env.vec_step` of :class:`~jaxprior.envs.excavator.ExcavatorEnv`
  (thesis task, 60 Hz, 4 substeps) with uniform random actions, compiled as one ``lax.scan`` of ``--steps``
  batched steps; steady env-steps/s (compilation excluded, reported apart) at each ``--excavator-envs`` count;
* **excavator training**: the compiled PPO iteration of ``jaxprior reward train`` with the Dynamic+Safety reward
  hook (``benchmarks.reward_chapter.ppo_rate``: the learned priors of a 2-epoch fit on a fresh 16-operator
  dataset, since the rate does not depend on how well they are fitted) at the ``cpu`` and ``medium`` presets'
  world counts;
* **humanoid physics**: ``vec_step`` of :class:`~jaxprior.stride.task_env.HumanoidTaskEnv` (the ``cpu`` STRIDE
  preset's task env) with random actions;
* **humanoid training**: PPO + AMP + STRIDE (``benchmarks.stride_humanoid``'s ``ours_amp``: the PPO object
  ``CurriculumSetup.ppo("stride", 0, behaviour)`` builds) at the ``cpu`` preset and at ``paper``'s world count.

Ratios ``mujoco / mjx`` per row.  ``uptime`` load averages are recorded before and after each engine's part:
other jobs sharing the cores make every rate a lower bound of the idle machine's (and the ratio noisier).

Usage: ``python -m benchmarks.physics_engines [--parts excavator_physics,excavator_ppo,humanoid_physics,humanoid_ppo]
[--engines mujoco,mjx] [--out NAME]`` (``benchmarks/results/NAME.json``, never overwritten: ``common.write_result``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np

PARTS = ("excavator_physics", "excavator_ppo", "humanoid_physics", "humanoid_ppo")


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _log(msg):
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def physics_rate(env, num_envs: int, steps: int, episode_length: int, seed: int = 0) -> dict:
    from jaxprior.core.env import vec_reset, vec_step

    def run(vs, key):
        def body(carry, k):
            vs = carry
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            vs, out = vec_step(env, vs, a, episode_length=episode_length)
            return vs, out.reward.mean()

        return jax.lax.scan(body, vs, jax.random.split(key, steps))

    key = jax.random.PRNGKey(seed)
    vs = vec_reset(env, key, num_envs)
    t0 = time.perf_counter()
    fn = jax.jit(run).lower(vs, key).compile()
    compile_s = time.perf_counter() - t0
    vs, r = jax.block_until_ready(fn(vs, key))  # warm-up
    t1 = time.perf_counter()
    vs, r = jax.block_until_ready(fn(vs, jax.random.PRNGKey(seed + 1)))
    wall = time.perf_counter() - t1
    return {"num_envs": num_envs, "steps": steps, "compile_s": compile_s, "timed_s": wall,
            "env_steps_per_s": num_envs * steps / wall, "finite": bool(np.isfinite(np.asarray(r)).all())}


def raw_c_rate(mj_model, nsim: int, nstep: int, calls: int = 20) -> dict:
    """The ceiling: bare ``mj_step`` of the same model on mujoco's batch pool (``mujoco.batch.Batch.step``),
    no servo law, no events, no JAX - physics steps/s of ``nsim`` worlds."""
    from mujoco import batch as mjbatch

    from jaxprior.envs import cphysics

    b = mjbatch.Batch(mj_model, nsim=nsim, nthread=cphysics.default_threads())
    b.step(nstep=nstep)
    t = time.perf_counter()
    for _ in range(calls):
        b.step(nstep=nstep)
    wall = time.perf_counter() - t
    return {"num_envs": nsim, "physics_steps_per_s": nsim * nstep * calls / wall}


def excavator_physics(engine, envs_list, steps):
    from jaxprior.envs.excavator import ExcavatorConfig, ExcavatorEnv

    env = ExcavatorEnv(ExcavatorConfig(physics=engine))
    out = {}
    for n in envs_list:
        out[str(n)] = physics_rate(env, n, steps, 280)
        out[str(n)]["physics_steps_per_s"] = out[str(n)]["env_steps_per_s"] * env.n_physics
        if engine == "mujoco":
            out[str(n)]["bare_mj_step"] = raw_c_rate(env.mj_model, n, env.n_physics)
        _log(f"excavator physics {engine} {n} worlds: {out[str(n)]}")
    return out


def excavator_ppo(engine, presets, updates, prior):
    from experiments import get as get_preset
    from benchmarks.reward_chapter import ppo_rate

    out = {}
    for name in presets:
        cfg = dataclasses.replace(get_preset("reward", name), physics=engine)
        out[name] = ppo_rate(prior, "dynamic_safety", cfg, cfg.ppo, updates, 0)
        out[name]["num_envs"] = cfg.ppo.num_envs
        _log(f"excavator ppo {engine} {name}: {out[name]}")
    return out


def _fit_prior():
    from experiments import get as get_preset
    from jaxprior.reward import kl_reward, operators
    from jaxprior.reward.dataset import split_experts

    cfg = get_preset("reward", "cpu")
    with tempfile.TemporaryDirectory() as tmp:
        ds = operators.make_dataset(tmp, operators=16, seed=0, progress=False)
        split = split_experts(ds, 1, seed=0)
        prior, _ = kl_reward.fit_expert_prior(ds, split, key=jax.random.PRNGKey(0), epochs=2,
                                              batch_size=cfg.prior_batch_size, lr=cfg.prior_lr, stride=8)
    return prior


def _stride_cfg(engine, preset_name, num_envs=None):
    from experiments import get as get_preset
    from jaxprior.stride.motion.gaits import canonical_behaviour

    base = get_preset("stride", preset_name)
    ppo = base.ppo if num_envs is None else dataclasses.replace(base.ppo, num_envs=num_envs)
    return dataclasses.replace(base, task_env=dataclasses.replace(base.task_env, physics=engine), ppo=ppo,
                               behaviours=(canonical_behaviour(base.behaviours[0]),))


def humanoid_physics(engine, envs_list, steps):
    from jaxprior.stride import curriculum

    out = {}
    cfg = _stride_cfg(engine, "cpu")
    setup = curriculum.CurriculumSetup(cfg)
    env = setup.env(cfg.behaviours[0])
    for n in envs_list:
        out[str(n)] = physics_rate(env, n, steps, 1000)
        if engine == "mujoco":
            out[str(n)]["bare_mj_step"] = raw_c_rate(env.worlds.model, n, env._n_frames)
        _log(f"humanoid physics {engine} {n} worlds: {out[str(n)]}")
    return out


def humanoid_ppo(engine, rows, updates):
    from benchmarks.stride_humanoid import time_ours
    from jaxprior.stride import curriculum

    out = {}
    for label, preset_name, n in rows:
        cfg = _stride_cfg(engine, preset_name, n)
        setup = curriculum.CurriculumSetup(cfg)
        ppo = setup.ppo("stride", 0, cfg.behaviours[0])
        chunk = ppo.config.updates_per_chunk
        out[label] = time_ours(f"humanoid {engine} {label}", ppo, jax.jit(ppo.init), max(2 * chunk, updates), 0)
        out[label]["num_envs"] = ppo.config.num_envs
        out[label]["batch_size"] = ppo.config.batch_size
        _log(f"humanoid ppo {engine} {label}: {out[label]['env_steps_per_s_steady']:.0f} env-steps/s steady")
    return out


def main(argv=None):
    from benchmarks.common import write_result
    from experiments import get as get_preset

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--parts", default=",".join(PARTS))
    p.add_argument("--engines", default="mujoco,mjx")
    p.add_argument("--excavator-envs", default="", help="world counts of the physics rows (default: the reward cpu, medium presets')")
    p.add_argument("--humanoid-envs", default="", help="world counts of the humanoid physics rows (default: stride cpu, paper)")
    p.add_argument("--steps", type=int, default=40, help="batched env steps in a timed physics call")
    p.add_argument("--ppo-updates", type=int, default=2, help="PPO iterations in the timed excavator call")
    p.add_argument("--stride-updates", type=int, default=4, help="PPO+AMP iterations of a humanoid row (first chunk = compile)")
    p.add_argument("--out", default="physics_engines_20261225")
    args = p.parse_args(argv)
    parts = [x for x in args.parts.split(",") if x]
    engines = [x for x in args.engines.split(",") if x]
    bad = [x for x in parts if x not in PARTS] + [e for e in engines if e not in ("mujoco", "mjx")]
    if bad:
        raise SystemExit(f"physics_engines: unknown part/engine {bad}; expected parts from {PARTS}, engines mujoco,mjx")
    exc_presets = ("cpu", "medium")
    exc_envs = [int(x) for x in args.excavator_envs.split(",")] if args.excavator_envs else \
        sorted({get_preset("reward", n).ppo.num_envs for n in exc_presets})
    hum_paper = get_preset("stride", "paper").ppo.num_envs
    hum_cpu = get_preset("stride", "cpu").ppo.num_envs
    hum_envs = [int(x) for x in args.humanoid_envs.split(",")] if args.humanoid_envs else [hum_cpu, hum_paper]
    from jaxprior.envs import cphysics

    figures: dict = {"load_start": _load(), "cpus": os.cpu_count(), "threads": cphysics.default_threads(),
                     **{e: {} for e in engines}}
    config = dict(vars(args), excavator_envs=exc_envs, humanoid_envs=hum_envs)
    prior = _fit_prior() if "excavator_ppo" in parts else None
    runners = {
        "excavator_physics": lambda e: excavator_physics(e, exc_envs, args.steps),
        "excavator_ppo": lambda e: excavator_ppo(e, exc_presets, args.ppo_updates, prior),
        "humanoid_physics": lambda e: humanoid_physics(e, hum_envs, args.steps),
        "humanoid_ppo": lambda e: humanoid_ppo(e, [("cpu", "cpu", None), ("paper_worlds", "cpu", hum_paper)],
                                               args.stride_updates),
    }
    keys = {"excavator_physics": "env_steps_per_s", "excavator_ppo": "env_steps_per_s",
            "humanoid_physics": "env_steps_per_s", "humanoid_ppo": "env_steps_per_s_steady"}
    # part by part, both engines back to back (the same load), the record rewritten after each part so that
    # an interrupted run keeps what it measured
    for part in parts:
        for engine in engines:
            t = time.perf_counter()
            load = _load()
            figures[engine][part] = runners[part](engine)
            figures[engine][part + "_load"] = {"before": load, "after": _load(), "wall_s": time.perf_counter() - t}
        if len(engines) == 2:
            c, m = figures["mujoco"][part], figures["mjx"][part]
            figures.setdefault("ratio_mujoco_over_mjx", {})[part] = {row: c[row][keys[part]] / m[row][keys[part]]
                                                                     for row in c}
            _log(f"ratio {part}: {figures['ratio_mujoco_over_mjx'][part]}")
        figures["parts_done"] = parts[: parts.index(part) + 1]
        figures["load_end"] = _load()
        path = write_result(args.out, config, figures)
    _log(f"wrote {path}")


if __name__ == "__main__":
    main()
