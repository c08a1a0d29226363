"""STRIDE on the MJX humanoid: our PPO + AMP loop against Brax's ``ppo.train``, and one base behaviour's wall-clock.

Two sections (``--section``), one JSON record (``write_result("stride_humanoid", ...)``; the base section run
alone writes ``stride_humanoid_base`` so that the two can run as separate commands):

**throughput** (default) — env-steps/s side by side in one process, same backend (MJX), world count,
unroll, minibatching, epochs and MLP widths:

* ``ours_amp``: :func:`jaxprior.core.ppo.make_train` on :class:`~jaxprior.stride.task_env.HumanoidTaskEnv`
  with the :class:`~jaxprior.stride.amp.AMPHook` (style reward and discriminator update inside the
  compiled iteration) and the STRIDE network of behaviour 1 (:class:`~jaxprior.stride.policy.StridePolicy`
  ``(k=1)``) — the very PPO object ``CurriculumSetup.ppo("stride", 0, behaviour)`` builds for
  :func:`~jaxprior.stride.curriculum.run_curriculum`;
* ``ours_amp_mlp`` (optional, ``--trainers``): the same with the MLP policy (the ``amp_scratch`` baseline);
* ``ours_plain``: plain PPO (no hook, MLP policy of ``--hidden``) on the same task env, to isolate AMP's cost;
* ``brax``: ``brax.training.agents.ppo.train`` on ``brax.envs.get_environment("humanoid", backend="mjx")``
  with evaluations off (``run_evals=False``).

Per trainer: compilation + first chunk (ours: the first ``updates_per_chunk`` iterations; Brax: its first
training epoch), steady env-steps/s over the rest (compilation excluded; for Brax from its own
``training/walltime`` over epochs 3.., because its second epoch call compiles again), wall-clock; then
``ours_amp / brax`` and ``ours_plain / brax`` (target >= 1). The env-step budget is rounded so that every trainer takes exactly the same number of env
steps in whole chunks (ours: one compiled chunk length only, no recompilation mid-run) and whole Brax
training steps.

The envs are not identical (recorded in ``figures["env_note"]``): both step the *same* Brax MJX humanoid
system — our task env builds it with ``brax.envs.get_environment("humanoid", backend="mjx")`` and calls
its ``pipeline_step`` and ``_get_obs``, with Brax's action scaling, and the record holds a fingerprint of
both systems (sizes, timestep, sub-steps, solver iterations, hash of masses, geom sizes, gears, damping,
joint ranges) — but ours adds a heading goal, an observation window of ``window_frames`` frames, the AMP
features of every state (forward kinematics by a tree walk) and its own reward and fall test (torso below
0.8 m; Brax: outside 1.0-2.0 m). Ours samples a clipped Gaussian, Brax a tanh-squashed one.

**base** (``--base-behaviour``) — the wall-clock of the first behaviour of a preset's curriculum with the
``stride`` method, through :func:`run_curriculum` itself (checkpoints, metrics, success test and the
final re-evaluation included) into a temporary directory. A probe first compiles the behaviour's PPO and
times two chunks of it (compilation = first chunk − second chunk); the same compiled program is then
reused by the run (``run_curriculum(..., setup=setup)``, as ``jaxprior.stride.experiment.train`` shares one setup).
If the requested ``--max-updates`` would not fit in ``--time-limit`` seconds at the probed rate, the cap
is lowered to what fits and the run is marked **censored**. Reported: wall-clock, updates done, whether
and at which update the success threshold was reached, s/update, and the **projected** wall-clock of the
preset's full cap (``max_updates`` per behaviour × the curriculum's behaviours, plus one compilation per
behaviour, because STRIDE's ``k`` is static). Projections are labelled ``projected_*``; behaviours 2-8
use a larger STRIDE network (k active slots), so the projection from behaviour 1 is a lower bound.
For reference, the thesis trains one base behaviour in 1.4 h on an RTX 4070 with 512 IsaacGym worlds; our
target is <= 10 minutes on one H100.

Brax 0.14.2 calls ``jax.device_put_replicated`` (removed in jax 0.10): restored by the same one-line shim
as ``benchmarks/ppo_vs_brax.py``, for the baseline only.

Usage::

    python -m benchmarks.stride_humanoid --num-envs 16 --unroll 8 --minibatches 2 --epochs 1 --steps 4096 --preset cpu
    python -m benchmarks.stride_humanoid --base-behaviour --preset cpu --max-updates 6
    python -m benchmarks.run stride_humanoid -- --preset paper --num-envs 4096 --steps 5000000
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import math
import pathlib
import tempfile
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.envs.quiet_imports import quiet_import


def _shim_brax():
    if not hasattr(jax, "device_put_replicated"):
        jax.device_put_replicated = lambda x, devices: jax.tree.map(lambda a: jnp.stack([a] * len(devices)), x)


def _log(msg: str) -> None:
    print(f"[stride_humanoid {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _on_gpu() -> bool:
    return jax.devices()[0].platform != "cpu"


def preset(name: str):
    """The ``experiments/stride.py`` preset ``name`` (exits with a one-line message for an unknown name)."""
    from experiments.stride import PRESETS

    if name not in PRESETS:
        raise SystemExit(f"stride_humanoid: --preset must be one of {sorted(PRESETS)}, got {name!r}")
    return PRESETS[name]()


def model_fingerprint(brax_env) -> dict:
    """Sizes, timestep, sub-steps, solver settings and a hash of the physical constants of a Brax env's system."""
    s = brax_env.sys
    h = hashlib.sha1()
    for k in ("body_mass", "geom_size", "actuator_gear", "dof_damping", "jnt_range", "actuator_ctrlrange"):
        h.update(np.ascontiguousarray(np.asarray(getattr(s, k), np.float64)).tobytes())
    return {
        "nq": int(s.nq), "nv": int(s.nv), "nu": int(s.nu), "nbody": int(s.nbody),
        "timestep": float(s.opt.timestep), "n_frames": int(getattr(brax_env, "_n_frames", -1)),
        "control_dt": float(brax_env.dt), "solver_iterations": int(s.opt.iterations),
        "solver_ls_iterations": int(s.opt.ls_iterations), "constants_sha1": h.hexdigest(),
    }


# ----------------------------------------------------------------------------------------------------
# Section 1: throughput, side by side
# ----------------------------------------------------------------------------------------------------


def bench_config(args, base):
    """The preset with the benchmark's PPO sizes (one behaviour; ``max_updates`` = the run's updates)."""
    from jaxprior.stride.motion.gaits import canonical_behaviour

    ppo = dataclasses.replace(
        base.ppo,
        num_envs=args.num_envs,
        rollout_length=args.unroll,
        num_minibatches=args.minibatches,
        update_epochs=args.epochs,
        policy_hidden=tuple(args.hidden),
        value_hidden=tuple(args.hidden),
        updates_per_chunk=args.updates_per_chunk,
        episode_length=args.episode_length,
    )
    return dataclasses.replace(base, behaviours=(canonical_behaviour(args.behaviour),), ppo=ppo,
                               max_updates=args.updates)


def time_ours(label: str, ppo, init_fn, num_updates: int, seed: int) -> dict:
    c = ppo.config
    n = c.updates_per_chunk
    _log(f"{label}: init + compile, then {num_updates} updates in chunks of {n} ({c.batch_size} env steps each)")
    t0 = time.perf_counter()
    state = jax.block_until_ready(init_fn(jax.random.PRNGKey(seed)))
    t_init = time.perf_counter()
    done, chunk_s, metrics = 0, [], None
    while done < num_updates:
        t = time.perf_counter()
        state, metrics = ppo.chunk(state, n)
        jax.block_until_ready(metrics)
        chunk_s.append(time.perf_counter() - t)
        done += n
        _log(f"{label}: {done}/{num_updates} updates, chunk {chunk_s[-1]:.2f} s "
             f"({n * c.batch_size / chunk_s[-1]:.0f} env-steps/s{' incl. compile' if len(chunk_s) == 1 else ''})")
    wall = time.perf_counter() - t0
    steady_s = sum(chunk_s[1:])
    steady = (done - n) * c.batch_size / steady_s if steady_s > 0 else float("nan")
    m = jax.device_get(metrics)
    out = {
        "env_steps": done * c.batch_size,
        "updates": done,
        "init_s": t_init - t0,
        "first_chunk_s": chunk_s[0],
        "chunk_s": chunk_s,
        "compile_s_est": chunk_s[0] - (steady_s / (len(chunk_s) - 1)) if len(chunk_s) > 1 else float("nan"),
        "wall_s": wall,
        "env_steps_per_s_total": done * c.batch_size / wall,
        "env_steps_per_s_steady": steady,
        "s_per_update_steady": steady_s / (done - n) if done > n else float("nan"),
        "last_reward": float(np.asarray(m["reward"])[-1]),
    }
    for k in ("amp/style_reward", "amp/task_reward", "amp/disc_loss"):
        if k in m:
            out[k.replace("/", "_")] = float(np.asarray(m[k])[-1])
    return out


def run_brax(args, env_steps: int) -> dict:
    _shim_brax()
    import functools
    import warnings

    import flax.linen as nn
    quiet_import("brax.envs")  # without mujoco's Warp notices
    from brax import envs
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = envs.get_environment("humanoid", backend="mjx")
    acts = {"tanh": nn.tanh, "relu": nn.relu, "swish": nn.swish, "elu": nn.elu}
    net = functools.partial(
        ppo_networks.make_ppo_networks,
        policy_hidden_layer_sizes=tuple(args.hidden),
        value_hidden_layer_sizes=tuple(args.hidden),
        activation=acts[args.activation],
    )
    times, steps, train_wall = [], [], []
    t0 = time.perf_counter()

    def progress(step, metrics):
        times.append(time.perf_counter())
        steps.append(int(step))
        train_wall.append(float(metrics.get("training/walltime", np.nan)))
        _log(f"brax: {step}/{env_steps} env steps, {times[-1] - t0:.1f} s")

    _log(f"brax: ppo.train on humanoid/mjx, {env_steps} env steps in {args.brax_evals - 1} epochs")
    brax_ppo.train(
        environment=env,
        num_timesteps=env_steps,
        num_evals=args.brax_evals,
        run_evals=False,
        episode_length=args.episode_length,
        num_envs=args.num_envs,
        learning_rate=args.lr,
        entropy_cost=args.entropy,
        discounting=args.gamma,
        gae_lambda=args.gae_lambda,
        unroll_length=args.unroll,
        batch_size=args.num_envs // args.minibatches,  # trajectories per minibatch: the same samples per update
        num_minibatches=args.minibatches,
        num_updates_per_batch=args.epochs,
        normalize_observations=True,
        clipping_epsilon=0.2,
        max_grad_norm=args.max_grad_norm,
        # The humanoid sets no info['time_out']; Brax handles time-limit truncation through its episode
        # wrapper's 'truncation' flag in the GAE instead (its default path).
        bootstrap_on_timeout=False,
        network_factory=net,
        seed=args.seed,
        progress_fn=progress,
    )
    t_end = time.perf_counter()
    # progress_fn runs after every training epoch (no evaluations). The first epoch compiles; on jax 0.10 /
    # brax 0.14.2 we also saw the *second* call of Brax's pmapped epoch take compile time (its carried
    # state's types change after the first call), so the steady rate counts epochs 3.. only, from Brax's
    # own 'training/walltime' (a running sum of epoch times); the per-epoch times are recorded as well.
    epoch_s = list(np.diff([0.0] + train_wall))
    skip = 2
    steady_s = train_wall[-1] - train_wall[skip - 1] if len(steps) > skip else float("nan")
    steady = (steps[-1] - steps[skip - 1]) / steady_s if len(steps) > skip else float("nan")
    per_epoch = steady_s / (len(steps) - skip) if len(steps) > skip else float("nan")
    return {
        "env_steps": steps[-1],
        "epoch_s": epoch_s,
        "steady_epochs": len(steps) - skip,
        "first_chunk_s": times[0] - t0,
        "compile_s_est": train_wall[skip - 1] - skip * per_epoch if len(steps) > skip else float("nan"),
        "wall_s": t_end - t0,
        "env_steps_per_s_total": steps[-1] / (t_end - t0),
        "env_steps_per_s_steady": steady,
    }


def run_throughput(args) -> tuple[dict, dict]:
    from jaxprior.core.ppo import make_train
    from jaxprior.stride import curriculum

    base = preset(args.preset)
    for name, default in (("num_envs", 4096 if _on_gpu() else 16), ("unroll", base.ppo.rollout_length),
                          ("minibatches", base.ppo.num_minibatches), ("epochs", base.ppo.update_epochs),
                          ("hidden", list(base.ppo.policy_hidden)), ("updates_per_chunk", base.ppo.updates_per_chunk),
                          ("episode_length", base.ppo.episode_length), ("lr", base.ppo.learning_rate),
                          ("gamma", base.ppo.gamma), ("gae_lambda", base.ppo.gae_lambda),
                          ("entropy", base.ppo.entropy_coef), ("max_grad_norm", base.ppo.max_grad_norm),
                          ("steps", 5_000_000 if _on_gpu() else 8192), ("behaviour", base.behaviours[0])):
        if getattr(args, name) is None:
            setattr(args, name, default)
    args.activation = base.ppo.activation
    if args.num_envs % args.minibatches:
        raise SystemExit(
            f"stride_humanoid: --num-envs ({args.num_envs}) must be divisible by --minibatches ({args.minibatches}) "
            "so that Brax's minibatches hold whole trajectories of the same size as ours"
        )
    trainers = [t for t in args.trainers if not (args.skip_brax and t == "brax")]
    batch = args.num_envs * args.unroll
    chunk = args.updates_per_chunk
    quantum = math.lcm(chunk, args.brax_evals - 1) if "brax" in trainers else chunk
    args.updates = max(2 * chunk, quantum, round(args.steps / batch / quantum) * quantum)
    if args.updates % quantum:
        args.updates = math.ceil(args.updates / quantum) * quantum
    env_steps = args.updates * batch
    _log(f"throughput: {args.updates} PPO updates x {batch} = {env_steps} env steps per trainer "
         f"(asked {args.steps}; rounded to whole chunks of {chunk} and {args.brax_evals - 1} Brax epochs)")
    cfg = bench_config(args, base)
    setup = curriculum.CurriculumSetup(cfg)
    name = cfg.behaviours[0]
    env = setup.env(name)
    figures: dict = {"behaviour": name, "trainers": trainers}
    if "ours_amp" in trainers:
        ppo = setup.ppo("stride", 0, name)
        figures["ours_amp"] = time_ours("ours_amp (PPO + AMP, STRIDE k=1)", ppo, jax.jit(ppo.init), args.updates, args.seed)
    if "ours_amp_mlp" in trainers:
        ppo = setup.ppo("amp_scratch", 0, name)
        figures["ours_amp_mlp"] = time_ours("ours_amp_mlp (PPO + AMP, MLP)", ppo, jax.jit(ppo.init), args.updates, args.seed)
    if "ours_plain" in trainers:
        ppo = make_train(setup.ppo_config, env)
        figures["ours_plain"] = time_ours("ours_plain (PPO, MLP, no AMP)", ppo, jax.jit(ppo.init), args.updates, args.seed)
    if "brax" in trainers:
        figures["brax"] = run_brax(args, env_steps)
        b = figures["brax"]["env_steps_per_s_steady"]
        for t in ("ours_amp", "ours_amp_mlp", "ours_plain"):
            if t in figures:
                figures[f"steady_ratio_{t}_vs_brax"] = figures[t]["env_steps_per_s_steady"] / b
    brax_envs = quiet_import("brax.envs")
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = brax_envs.get_environment("humanoid", backend="mjx")
    fp_ours, fp_brax = model_fingerprint(env.brax_env), model_fingerprint(ref)
    figures["model_ours"] = fp_ours
    figures["model_brax"] = fp_brax
    figures["same_physics_model"] = fp_ours == fp_brax
    figures["env_note"] = (
        "Both trainers step the Brax MJX humanoid system (brax.envs.get_environment('humanoid', backend='mjx'); "
        f"same model fingerprint: {fp_ours == fp_brax}) with Brax's action scaling and 244-d frame. Ours adds a "
        f"heading goal, a {env.config.window_frames}-frame observation window (obs {env.observation_size} vs 244), "
        "the AMP features of every state (tree forward kinematics), its own reward and fall test (torso < "
        f"{env.config.fall_height} m; Brax: outside 1.0-2.0 m); ours samples a clipped Gaussian, Brax a tanh "
        "Gaussian. ours_amp also runs STRIDE's network and the discriminator update "
        f"({cfg.amp.disc_steps} steps of {cfg.amp.batch_size} per iteration) inside each iteration."
    )
    config = {k: v for k, v in vars(args).items()}
    config["section"] = "throughput"
    config["env_steps_per_trainer"] = env_steps
    config["amp"] = dataclasses.asdict(cfg.amp)
    config["stride"] = dataclasses.asdict(setup.stride_config)
    config["task_env"] = dataclasses.asdict(cfg.task_env)
    return config, figures


# ----------------------------------------------------------------------------------------------------
# Section 2: wall-clock of one base behaviour through run_curriculum
# ----------------------------------------------------------------------------------------------------


class _Watcher:
    """Polls the metrics file of a running curriculum (behaviour 1): records when each PPO iteration's row
    appeared (``times[i]`` = seconds after start when ``i + 1`` rows were there) and prints a progress line
    every ``every`` seconds."""

    def __init__(self, root: pathlib.Path, total: int, every: float = 30.0, poll: float = 0.25):
        self.root, self.total, self.every, self.poll = root, total, every, poll
        self.times: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._t0 = time.perf_counter()

    def _count(self) -> int:
        files = list(self.root.glob("stride/01_*/metrics.jsonl"))
        if not files:
            return 0
        with files[0].open() as fh:
            return sum(1 for line in fh if line.endswith("\n"))

    def _loop(self):
        last_print = 0.0
        while True:
            stopping = self._stop.wait(self.poll)
            now = time.perf_counter() - self._t0
            n = self._count()
            while len(self.times) < n:
                self.times.append(now)
            if now - last_print >= self.every:
                last_print = now
                _log(f"base: {n}/{self.total} updates logged after {now:.0f} s")
            if stopping:
                return

    def __enter__(self):
        self._t0 = time.perf_counter()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def run_base(args) -> tuple[dict, dict]:
    from jaxprior.stride import curriculum
    from jaxprior.stride.motion.gaits import canonical_behaviour

    base = preset(args.preset)
    name = canonical_behaviour(args.behaviour or base.behaviours[0])
    seg = base.ppo.updates_per_chunk
    asked = args.max_updates or base.max_updates
    requested = math.ceil(asked / seg) * seg  # whole segments: run_ppo compiles one chunk length only
    cfg = dataclasses.replace(base, behaviours=(name,), max_updates=requested)
    t_start = time.perf_counter()
    setup = curriculum.CurriculumSetup(cfg)
    ppo = setup.ppo("stride", 0, name)
    _log(f"base: probe — compile {name}'s STRIDE PPO + AMP and time 2 chunks of {seg} updates "
         f"({cfg.batch_size} env steps per update, preset {args.preset})")
    t = time.perf_counter()
    state = jax.block_until_ready(setup.init_state(ppo, jax.random.PRNGKey(cfg.seed)))
    init_s = time.perf_counter() - t
    probe = []
    for _ in range(2):
        t = time.perf_counter()
        state, m = ppo.chunk(state, seg)
        jax.block_until_ready(m)
        probe.append(time.perf_counter() - t)
        _log(f"base: probe chunk {len(probe)}: {probe[-1]:.2f} s")
    del state, m
    probe_s_per_update = probe[1] / seg
    compile_s = init_s + probe[0] - probe[1]
    elapsed = time.perf_counter() - t_start
    # What is left of the time limit, less a reserve of one compile time for the re-evaluation's program.
    left = args.time_limit - elapsed - compile_s
    fit = int(left // (probe_s_per_update * seg)) * seg if left > 0 else 0
    cap = max(seg, min(requested, fit))
    limited = cap < requested
    if limited:
        _log(f"base: {requested} updates would take about {requested * probe_s_per_update:.0f} s > what is left of "
             f"--time-limit {args.time_limit:.0f} s; capping at {cap} updates (censored)")
    run_cfg = dataclasses.replace(cfg, max_updates=cap)
    with tempfile.TemporaryDirectory(prefix="stride_base_") as tmp:
        _log(f"base: run_curriculum(stride, [{name}], max_updates={cap}) in {tmp}")
        t = time.perf_counter()
        with _Watcher(pathlib.Path(tmp), cap, every=args.watch_every) as watch:
            out = curriculum.run_curriculum(run_cfg, tmp, "stride", show_progress=False, setup=setup)
        run_wall = time.perf_counter() - t
    res = out["behaviours"][0]
    upd = res["updates"]
    rows_t = watch.times[:upd]
    # Segments of `seg` iterations (one run_ppo call each: chunk, metrics rows, checkpoint, success test).
    seg_ends = [rows_t[i - 1] for i in range(seg, len(rows_t) + 1, seg)]
    segment_s = list(np.diff([0.0] + seg_ends))
    train_s = rows_t[-1] if rows_t else float("nan")
    if len(seg_ends) > 1:
        s_per_update = (seg_ends[-1] - seg_ends[0]) / (seg * (len(seg_ends) - 1))
    else:
        s_per_update = train_s / max(upd, 1)
    after_s = run_wall - train_s  # policy/disc checkpoints + re-evaluation (its compile included)
    n_beh = len(base.behaviours)
    per_behaviour = compile_s + segment_s[0] + (base.max_updates - seg) * s_per_update + after_s
    figures = {
        "behaviour": name,
        "probe_init_s": init_s,
        "probe_first_chunk_s": probe[0],
        "probe_second_chunk_s": probe[1],
        "compile_s_est": compile_s,
        "probe_s_per_update": probe_s_per_update,
        "requested_max_updates": requested,
        "max_updates_run": cap,
        "capped_by_time_limit": limited,
        "updates": upd,
        "env_steps": res["env_steps"],
        "reached": res["reached"],
        "reached_at_update": res["epochs_to_threshold"] if res["reached"] else None,
        "censored": (not res["reached"]) and (limited or upd < base.max_updates),
        "final_style": res["final_style"],
        "final_task": res["final_task"],
        "frozen_check_ok": res["frozen_check"]["ok"],
        "run_curriculum_wall_s": run_wall,
        "behaviour_wall_s": res["wall_s"],
        "training_s_in_run": train_s,
        "segment_s": segment_s,
        "after_training_s": after_s,
        "total_wall_s_incl_probe": time.perf_counter() - t_start,
        "s_per_update_in_run": s_per_update,
        "env_steps_per_s_in_run": cfg.batch_size / s_per_update if s_per_update > 0 else float("nan"),
        "projected_one_behaviour_at_cap_s": per_behaviour,
        "projected_curriculum_at_cap_s": n_beh * per_behaviour,
        "projection_note": (
            f"PROJECTION, not a timed run: per behaviour = compile ({compile_s:.1f} s, probe) + first segment of the "
            f"run ({segment_s[0]:.1f} s) + (cap {base.max_updates} - {seg}) updates x {s_per_update:.4f} s/update "
            f"(later segments of run_curriculum: chunk, metrics, checkpoint, success test) + after-training "
            f"({after_s:.1f} s: policy/disc checkpoints, re-evaluation); x {n_beh} behaviours. Later behaviours "
            "run a larger STRIDE network (k active slots) and re-evaluate every earlier behaviour, so the "
            "curriculum figure is a lower bound; a behaviour that reaches the threshold stops earlier."
        ),
    }
    _log(f"base: {upd} updates, training {train_s:.1f} s (segments {', '.join(f'{x:.2f}' for x in segment_s)} s), "
         f"after-training {after_s:.1f} s, reached={res['reached']}; {s_per_update:.3f} s/update; PROJECTED full cap: "
         f"one behaviour {per_behaviour:.0f} s, curriculum {n_beh * per_behaviour:.0f} s")
    config = {
        "section": "base", "preset": args.preset, "behaviour": name, "time_limit_s": args.time_limit,
        "asked_max_updates": asked, "preset_max_updates": base.max_updates, "curriculum_behaviours": list(base.behaviours),
        "curriculum": dataclasses.asdict(run_cfg),
    }
    return config, figures


# ----------------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------------

TRAINERS = ("ours_amp", "ours_amp_mlp", "ours_plain", "brax")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--section", choices=("throughput", "base", "both"), default="throughput")
    p.add_argument("--base-behaviour", action="store_true", help="same as --section base")
    p.add_argument("--preset", default="", help="experiments/stride.py preset for STRIDE/AMP sizes (default: paper on a GPU, cpu otherwise)")
    p.add_argument("--behaviour", default=None, help="behaviour (default: the preset's first, Run)")
    g = p.add_argument_group("throughput (defaults: the preset's PPO values)")
    g.add_argument("--num-envs", type=int, default=None, help="worlds (default 4096 on a GPU, 16 on CPU)")
    g.add_argument("--unroll", type=int, default=None)
    g.add_argument("--minibatches", type=int, default=None)
    g.add_argument("--epochs", type=int, default=None)
    g.add_argument("--steps", type=int, default=None, help="env-step budget per trainer (default 5M on a GPU, 8192 on CPU)")
    g.add_argument("--hidden", type=int, nargs="+", default=None, help="MLP widths of ours_plain / ours_amp_mlp / brax")
    g.add_argument("--updates-per-chunk", type=int, default=None)
    g.add_argument("--episode-length", type=int, default=None)
    g.add_argument("--lr", type=float, default=None)
    g.add_argument("--gamma", type=float, default=None)
    g.add_argument("--gae-lambda", type=float, default=None)
    g.add_argument("--entropy", type=float, default=None)
    g.add_argument("--max-grad-norm", type=float, default=None)
    g.add_argument("--brax-evals", type=int, default=6, help="Brax num_evals: its run is split into num_evals - 1 epochs (the first two compile)")
    g.add_argument("--trainers", nargs="+", choices=TRAINERS, default=["ours_amp", "ours_plain", "brax"])
    g.add_argument("--skip-brax", action="store_true")
    g.add_argument("--seed", type=int, default=0)
    b = p.add_argument_group("base behaviour")
    b.add_argument("--max-updates", type=int, default=None, help="cap in PPO updates (default: the preset's; rounded up to whole chunks)")
    b.add_argument("--time-limit", type=float, default=480.0, help="seconds for the whole base section; beyond it the cap is lowered (censored)")
    b.add_argument("--watch-every", type=float, default=30.0, help="seconds between progress lines during run_curriculum")
    return p


def run(argv=None) -> dict:
    args = parser().parse_args(argv)
    if args.base_behaviour:
        args.section = "base"
    if not args.preset:
        args.preset = "paper" if _on_gpu() else "cpu"
    if args.brax_evals < 4:
        raise SystemExit(f"stride_humanoid: --brax-evals must be >= 4 (Brax's first two epochs compile; at least one more "
                         f"gives the steady rate), got {args.brax_evals}")
    config: dict = {"section": args.section, "preset": args.preset}
    figures: dict = {}
    if args.section in ("throughput", "both"):
        c, f = run_throughput(args)
        config["throughput"], figures["throughput"] = c, f
        for k, v in f.items():
            if k.startswith("steady_ratio"):
                _log(f"{k} = {v:.3f}")
    if args.section in ("base", "both"):
        c, f = run_base(args)
        config["base"], figures["base"] = c, f
    from benchmarks.common import write_result

    # The base section alone gets its own record name, so that running the two sections as two commands
    # (as a 10-minute device limit asks) does not overwrite the throughput record.
    write_result("stride_humanoid_base" if args.section == "base" else "stride_humanoid", config, figures)
    return figures


if __name__ == "__main__":
    run()
