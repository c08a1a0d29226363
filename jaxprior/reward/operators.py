"""Simulated excavator-operator population and the ``make-dataset`` recorder (thesis ch. 2, §2.2.3).

The thesis records 40 student sessions on the Vortex manoeuvring course (§2.2.3: 48 to 2000 steps at
60 Hz, mean ~600; ranked by the Table 2.2 penalties floored at -100; 7 of 40 score above -25 and are
the "experts" of §2.2.5).  Those recordings are not public, so this module *simulates* a population of
operators on the open MJX excavator (:mod:`jaxprior.envs.excavator`) and writes their sessions in the
dataset format of :mod:`jaxprior.reward.dataset`.  Nothing here is thesis data: it is a stand-in whose
experts/novices differ the way the thesis describes (experts: few infractions, smooth dynamics;
novices: collisions, jerky commands, longer sessions).

Operator model
--------------
Every operator follows the same plan - the careful route of :class:`~jaxprior.envs.excavator.spec.Course`:

1. bring the bucket teeth to a *clearance height* ``h`` above the start point,
2. swing at that height to above the goal (same 7 m radius),
3. lower to the goal; the env terminates once the teeth are within ``goal_tolerance`` of it.

The three Cartesian waypoints are turned into joint targets by
:func:`~jaxprior.envs.excavator.kinematics.inverse_kinematics` (bucket line kept at the start
elevation).  The operator tracks the current target with a proportional controller on joint angles
whose output is the env's four set-points in ``[-1, 1]``.  Human imperfection enters through the
per-operator :class:`OperatorParams`:

* **reaction lag**: the controller sees the joint angles of ``reaction_lag`` steps ago (a ring buffer
  in the scan carry), so it reacts late and, with a high gain, overshoots and oscillates;
* **overshoot**: the P-gain of joint ``j`` is ``(1 + overshoot) k_crit,j`` with
  ``k_crit,j = 1 / (4 τ_j)`` the gain that makes the linearised loop "integrator (set-point -> rate)
  + first-order hydraulic lag τ_j (:data:`spec.HYDRAULIC_TAU`)" critically damped: the loop
  ``τ s² + s + k`` has damping ratio ``ζ = 1/sqrt(1 + overshoot)`` (no lag), i.e. an overshoot fraction
  ``exp(-π ζ / sqrt(1 - ζ²))`` of a step (0 at ``overshoot = 0``, 16 % at 3); lag and the env's
  rate limits add to it.  Because the joints' acceleration is limited (:data:`spec.MAX_ACCEL`; the
  swing needs ~0.5 rad to stop from full speed), the commanded rate is also capped by a braking
  profile ``sqrt(2 a_b |error|)``: the operator slows down early enough to stop at the target if the
  machine decelerates at ``a_b = BRAKE_BELIEF (1 + overshoot) a_max``.  A careful operator plans with
  half the machine's deceleration; a careless one believes it brakes ``1 + overshoot`` times harder
  and swings past the target;
* **jerkiness**: Ornstein-Uhlenbeck noise on the set-points with standard deviation
  ``jerk_amplitude`` (set-point units) and bandwidth ``jerk_bandwidth_hz`` (correlation time
  ``1 / (2π bw)``);
* **clearance**: ``h = OBSTACLE_TOP + clearance_m`` with ``OBSTACLE_TOP`` the top of the tennis balls
  resting on the poles (~1.89 m): a negative margin sweeps the bucket through balls and poles;
* **corner cutting**: the operator moves on to the next waypoint once the (lagged) bucket teeth are
  within ``corner_cut_m`` of the current one - a large value swings before the lift is done and
  lowers before the swing is done (the careless "arc swipe" path the course is built to punish);
* **speed**: set-points are clipped to ``±speed`` (fraction of the max joint rates);
* **hesitation**: pauses with hands off the levers (set-points 0, the engine idles) start as a
  Poisson process of rate ``hesitation_rate_hz`` and last ``hesitation_s`` on average (exponential);
* **patience**: the session is cut at ``patience_steps`` (<= 2000) when the goal is not reached.

A latent **skill** ``s ∈ [0, 1]`` per operator sets every parameter: ``p = p_novice + (p_expert -
p_novice) · e_i ** k_i`` with ``e_i = clip(s + noise_i, 0, 1)``, an independent Gaussian ``noise_i`` per
parameter and operator (:data:`PARAMETER_RANGES`) and a skill-curve exponent ``k_i``
(:data:`SKILL_CURVE`, 1 where not listed), so skill maps monotonically to better parameters while operators
of equal skill still differ.  The default skill distribution is a Beta law calibrated (by running the
population, see :func:`sample_population`) to give about 7 experts in 40.

Calibration to Table 2.6's expert column
----------------------------------------
The population (``calibration="thesis"``, the default) is calibrated so that the experts' session averages
of torque, power and fuel rate fall in the expert column of Table 2.6 (torque 24-34 %, power 10-20 %, fuel
3-5, read as L/h: :mod:`jaxprior.envs.excavator.engine` says why and how our features map onto the
columns), that novices exceed them and that infractions grow as skill falls.  Most of the way is the engine
(the overrunning share of the joint power, low idle, power on demand; see that module).  The operators
add two changes to the earlier population (``calibration="uncalibrated"``: :data:`UNCALIBRATED_PARAMETER_RANGES`,
every parameter linear in skill), each an assumption of this model, not something the thesis reports:

* **speed** ``(0.8, 0.25)`` instead of ``(0.7, 0.4)``: experts drive the levers at a quarter of the joint
  rates, novices at 80 %.  The thesis' sessions last 600 steps (10 s) on average; our experts' sessions
  grow from ~360 to ~400 steps.
* **skill curve** ``k = 1/2`` for the *dynamic* parameters (reaction lag, overshoot, set-point noise and its
  bandwidth, speed), 1 for the route (clearance, corner cutting) and the pauses: lever control becomes
  smooth earlier in training than the route becomes safe, so a mid-skill operator (``s = 0.5``) is already
  71 % of the way to an expert's smoothness but only half way to an expert's clearance.  Without it the
  experts of the Table 2.2 score (most of whom have mid skill: the score counts only infractions) moved
  like novices: in one 40-operator draw (seed 0, sessions capped at 1,000 steps) with the calibrated engine
  and the new speeds, the 5 experts averaged 22 % power (11-39 %); with the curve too, the 6 experts of the
  same draw averaged 16 % (8-26 %), the 34 novices 27 %.

Both were chosen while looking at simulated experts' averages against the thesis' ranges (two 40-operator
draws with sessions capped at 1,000 steps).  On the 200-operator dataset (seed 0,
docs/results/ch2_calibrated_dataset.md) the 47 experts average 29.0 % torque, 16.2 % power and 4.9 L/h
(95 % intervals 25.7-32.2, 13.8-18.5, 4.3-5.6), the 153 novices 42.2 %, 26.5 % and 7.8 L/h; one by one the
experts spread wider than the thesis' ranges (28 % of them inside all three).

Deviations from the thesis (all forced by the thesis' data being private): the operators are scripted
controllers, not people; a session is one attempt of the course (the thesis' sessions are whole
attempts too); rows are recorded after every 60 Hz env step (row ``t`` is the state after the ``t``-th
command), so ``time_s = (t + 1) · dt``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from pathlib import Path
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core.env import EnvState
from jaxprior.envs.excavator import kinematics as kin
from jaxprior.envs.excavator import spec
from jaxprior.reward import dataset as ds
from jaxprior.envs.excavator import events

__all__ = [
    "OperatorParams",
    "PARAMETER_RANGES",
    "DEFAULT_SKILL_BETA",
    "OBSTACLE_TOP",
    "sample_population",
    "operator_plan",
    "run_sessions",
    "session_columns",
    "dataset_summary",
    "CHUNK",
    "make_dataset",
    "drive_from_commands",
    "parse_commands",
]

#: Top of the highest obstacle on the swing path: a tennis ball resting on its pole (m).
OBSTACLE_TOP = float(spec.ball_rest_height() + spec.BALL_RADIUS)

#: ``name: (value at skill 0 (novice), value at skill 1 (expert))`` of each skill-driven parameter, as before the
#: Table 2.6 calibration (``calibration="uncalibrated"``).
UNCALIBRATED_PARAMETER_RANGES: Mapping[str, tuple[float, float]] = {
    "reaction_lag": (24.0, 6.0),  # steps at 60 Hz: 0.4 s -> 0.1 s
    "overshoot": (3.0, 0.0),  # gain multiple beyond critical damping
    "jerk_amplitude": (0.30, 0.02),  # set-point units
    "jerk_bandwidth_hz": (3.0, 0.5),
    "clearance_m": (-1.4, 0.9),  # teeth height above OBSTACLE_TOP while swinging (novice: ~0.5 m)
    "corner_cut_m": (2.0, 0.25),
    "speed": (0.7, 0.4),  # novices push the levers further; experts move smoothly at a moderate rate
    "hesitation_rate_hz": (0.5, 0.02),
    "hesitation_s": (1.5, 0.3),
}

#: The calibrated population (the default; see "Calibration" in the module docstring): the uncalibrated ranges
#: with CALIBRATED_CHANGES applied.
CALIBRATED_CHANGES: Mapping[str, tuple[float, float]] = {
    "speed": (0.8, 0.25),
}
PARAMETER_RANGES: Mapping[str, tuple[float, float]] = {**UNCALIBRATED_PARAMETER_RANGES, **CALIBRATED_CHANGES}
#: Skill curve of the calibrated population: parameter ``name`` is interpolated at ``eff ** SKILL_CURVE[name]``
#: (``eff`` = the operator's jittered skill in [0, 1]; 1 = linear, as every parameter of the uncalibrated one).
SKILL_CURVE: Mapping[str, float] = {
    "reaction_lag": 0.5,
    "overshoot": 0.5,
    "jerk_amplitude": 0.5,
    "jerk_bandwidth_hz": 0.5,
    "speed": 0.5,
}

#: Named populations: operator parameter ranges and the excavator engine they are simulated with.
CALIBRATIONS = ("thesis", "uncalibrated")
#: The population ``make_dataset`` draws unless told otherwise.
DEFAULT_CALIBRATION = "thesis"


def _check_calibration(calibration) -> str:
    if calibration not in CALIBRATIONS:
        raise ValueError(f"operators: calibration must be one of {', '.join(CALIBRATIONS)}, got {calibration!r}")
    return calibration


def parameter_ranges(calibration: str = DEFAULT_CALIBRATION) -> Mapping[str, tuple[float, float]]:
    """The ``(novice, expert)`` range of each skill-driven parameter of population ``calibration``."""
    return PARAMETER_RANGES if _check_calibration(calibration) == "thesis" else UNCALIBRATED_PARAMETER_RANGES


def engine_params(calibration: str = DEFAULT_CALIBRATION):
    """The :class:`~jaxprior.envs.excavator.engine.EngineParams` population ``calibration`` is simulated with."""
    from jaxprior.envs.excavator.engine import EngineParams

    return EngineParams() if _check_calibration(calibration) == "thesis" else EngineParams.uncalibrated()

#: Beta(a, b) law of the latent skill when :func:`sample_population` is given no skill.
DEFAULT_SKILL_BETA = (2.0, 3.0)
#: Per-parameter standard deviation of the skill jitter (in skill units).
SKILL_NOISE = 0.12
#: Session cap range (steps) when the goal is not reached; independent of skill.
PATIENCE_RANGE = (1000.0, 2000.0)
#: Deceleration an operator with ``overshoot = 0`` plans with, as a fraction of :data:`spec.MAX_ACCEL`.
BRAKE_BELIEF = 0.5
#: Length of the reaction-lag ring buffer (steps); ``reaction_lag`` is clipped below it.
LAG_BUFFER = 32

_COLUMN_FROM_INFO = {"current_power_kw": "engine_power_kw"}
"""Dataset column -> env info key, where the names differ; every other column has the env's name."""

_EXTRA_INFO_COLUMNS = (
    "engine_power_pct",
    "engine_torque_pct",
    "engine_rpm_avg_pct",
    "fuel_rate_lph",
    "idle_count",
    "bucket_self_contact",
    "track_pressure_fl_kpa",
    "track_pressure_fr_kpa",
    "track_pressure_rl_kpa",
    "track_pressure_rr_kpa",
)
"""Optional Table 2.1 features written as extra columns when the env provides them."""


@struct.dataclass
class OperatorParams:
    """Per-operator parameters of the scripted operator; every field has shape ``(n,)`` (float32).

    Attributes:
      skill: latent skill in [0, 1] that drew the others (kept for analysis; not used by the controller).
      reaction_lag: steps (60 Hz) between the observed joint angles and the command built from them.
      overshoot: P-gain multiple beyond critical damping, gain = (1 + overshoot) / (4 τ_j) per joint.
      jerk_amplitude: standard deviation of the set-point noise (set-point units, before clipping).
      jerk_bandwidth_hz: bandwidth of that (Ornstein-Uhlenbeck) noise.
      clearance_m: height of the bucket teeth above :data:`OBSTACLE_TOP` during the swing (m).
      corner_cut_m: distance to a waypoint (m) at which the operator heads for the next one.
      speed: largest set-point magnitude used, a fraction of the max joint rates.
      hesitation_rate_hz: rate of hands-off pauses (per second).
      hesitation_s: mean duration of a pause (s).
      patience_steps: session cap (steps) when the goal is not reached (<= 2000).
    """

    skill: jax.Array
    reaction_lag: jax.Array
    overshoot: jax.Array
    jerk_amplitude: jax.Array
    jerk_bandwidth_hz: jax.Array
    clearance_m: jax.Array
    corner_cut_m: jax.Array
    speed: jax.Array
    hesitation_rate_hz: jax.Array
    hesitation_s: jax.Array
    patience_steps: jax.Array

    @property
    def n(self) -> int:
        return int(np.shape(self.skill)[0])

    def as_dict(self) -> dict[str, list[float]]:
        """Plain lists per field (for ``operators.json``)."""
        return {f: np.asarray(getattr(self, f), np.float64).tolist() for f in _FIELDS}


_FIELDS = (
    "skill",
    "reaction_lag",
    "overshoot",
    "jerk_amplitude",
    "jerk_bandwidth_hz",
    "clearance_m",
    "corner_cut_m",
    "speed",
    "hesitation_rate_hz",
    "hesitation_s",
    "patience_steps",
)


def sample_population(n: int, seed: int, *, skill=None, skill_noise: float = SKILL_NOISE,
                      calibration: str = DEFAULT_CALIBRATION) -> OperatorParams:
    """Draws ``n`` operators (seeded, numpy RNG, so the draw does not depend on the jax version).

    ``skill``: ``None`` draws each operator's skill from Beta(:data:`DEFAULT_SKILL_BETA`); a scalar or
    an ``(n,)`` array in [0, 1] fixes it.  Each parameter is then interpolated between its novice and
    expert values (:data:`PARAMETER_RANGES`) at ``clip(skill + N(0, skill_noise²), 0, 1)``, with an
    independent jitter per parameter and operator; ``patience_steps`` is uniform in
    :data:`PATIENCE_RANGE`.

    Calibration of the default law (``make_dataset(operators=40, seed=0)``, 2-core CPU, counted from
    the written index, never forced): Beta(2, 4) gave 4 experts of 40, Beta(2, 3.5) gave 4 and
    Beta(2, 3) (the default, :data:`DEFAULT_SKILL_BETA`) gave 9, the closest to the thesis' 7.  After the
    excavator gained joint armature (``spec.ARMATURE``) and the speed range was reversed (novices 0.7,
    experts 0.4 of the max rate, so that skill shows in the dynamic features: Pearson correlation
    of skill and session-average power -0.27, was 0.00), the same law gives 7 experts of 40.
    The expert count of one 40-operator draw is noisy (binomial, ~±2.5): operators of low skill
    sometimes get through cleanly and skilled ones sometimes clip a barrel.  The calibrated population
    (``calibration="thesis"``) with the same law gives 47 experts of 200 (23.5 %; uncalibrated 39 of 199) in
    ``make_dataset(operators=200, seed=0)``; the law was not re-tuned (docs/results/ch2_calibrated_dataset.md).
    """
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ValueError(f"sample_population: n must be a positive integer, got {n!r}")
    if skill_noise < 0:
        raise ValueError(f"sample_population: skill_noise must be >= 0, got {skill_noise}")
    rng = np.random.default_rng(seed)
    if skill is None:
        s = rng.beta(*DEFAULT_SKILL_BETA, size=n)
    else:
        s = np.broadcast_to(np.asarray(skill, np.float64), (n,)).copy() if np.ndim(skill) == 0 else np.asarray(skill, np.float64)
        if s.shape != (n,):
            raise ValueError(f"sample_population: skill must be a scalar or shape ({n},), got shape {s.shape}")
        if not np.all((s >= 0) & (s <= 1)):
            raise ValueError(f"sample_population: skill values must lie in [0, 1], got min {s.min()} max {s.max()}")
    ranges = parameter_ranges(calibration)
    names = list(ranges)
    jitter = rng.normal(0.0, skill_noise, size=(n, len(names)))
    eff = np.clip(s[:, None] + jitter, 0.0, 1.0)
    values = {}
    curve = SKILL_CURVE if calibration == "thesis" else {}
    for j, name in enumerate(names):
        lo, hi = ranges[name]
        values[name] = lo + (hi - lo) * eff[:, j] ** curve.get(name, 1.0)
    values["reaction_lag"] = np.clip(values["reaction_lag"], 0.0, LAG_BUFFER - 1)
    values["patience_steps"] = np.round(rng.uniform(*PATIENCE_RANGE, size=n))
    values["skill"] = s
    return OperatorParams(**{k: jnp.asarray(values[k], jnp.float32) for k in _FIELDS})


# --------------------------------------------------------------------------------------------------
# Environment (cached: building the MJX model and compiling the rollout are the slow parts)
# --------------------------------------------------------------------------------------------------

_ENVS: dict[Any, Any] = {}
_RUNNERS: dict[Any, Any] = {}


def _get_env(env_config=None, engine=None):
    from jaxprior.envs.excavator.engine import EngineParams
    from jaxprior.envs.excavator.env import ExcavatorConfig, ExcavatorEnv

    cfg = env_config if env_config is not None else ExcavatorConfig()
    if not isinstance(cfg, ExcavatorConfig):
        raise TypeError(f"operators: env_config must be an ExcavatorConfig, got {type(cfg).__name__}")
    engine = engine if engine is not None else EngineParams()
    if not isinstance(engine, EngineParams):
        raise TypeError(f"operators: engine must be an EngineParams, got {type(engine).__name__}")
    if (cfg, engine) not in _ENVS:
        _ENVS[(cfg, engine)] = ExcavatorEnv(cfg, engine=engine)
    return _ENVS[(cfg, engine)]


def operator_plan(env, params: OperatorParams) -> tuple[jax.Array, jax.Array]:
    """Cartesian waypoints ``(n, 3, 3)`` and their joint targets ``(n, 3, 4)`` of each operator.

    Waypoints: above the start at the clearance height, above the goal at that height, the goal.
    """
    start = jnp.asarray(env.start, jnp.float32)
    goal = jnp.asarray(env.goal, jnp.float32)
    h = OBSTACLE_TOP + jnp.asarray(params.clearance_m, jnp.float32)
    n = h.shape[0]
    up_start = jnp.stack([jnp.full((n,), start[0]), jnp.full((n,), start[1]), h], -1)
    up_goal = jnp.stack([jnp.full((n,), goal[0]), jnp.full((n,), goal[1]), h], -1)
    cart = jnp.stack([up_start, up_goal, jnp.broadcast_to(goal, (n, 3))], 1)
    elev = env.course.start_bucket_elevation
    joints = kin.inverse_kinematics(cart, elev)
    joints = joints.at[:, 2, :].set(jnp.asarray(env.goal_q, jnp.float32))
    return cart, joints


@struct.dataclass
class _Carry:
    env: EnvState
    qbuf: jax.Array  # (LAG_BUFFER, 4) observed joint angles, ring buffer
    phase: jax.Array  # () int32 current waypoint
    noise: jax.Array  # (4,) Ornstein-Uhlenbeck set-point noise
    pause: jax.Array  # () float32 steps of hands-off left
    done: jax.Array  # () bool: the session has ended (later steps are masked)
    length: jax.Array  # () int32 recorded steps


def _gains(overshoot):
    tau = jnp.asarray([spec.HYDRAULIC_TAU[j] for j in spec.JOINTS], jnp.float32)
    return (1.0 + overshoot)[..., None] / (4.0 * tau)


def _operator_step(env, p: OperatorParams, cart, joints, carry: _Carry, t, key, max_steps: int):
    """One 60 Hz step of one operator: observe (lagged), plan, command, step the env, bookkeeping."""
    dt = env.dt
    vmax = jnp.asarray([spec.MAX_RATE[j] for j in spec.JOINTS], jnp.float32)
    k_noise, k_pause, k_len = jax.random.split(key, 3)
    q_now = env.joint_angles(carry.env)
    qbuf = carry.qbuf.at[t % LAG_BUFFER].set(q_now)
    lag = jnp.clip(jnp.round(p.reaction_lag).astype(jnp.int32), 0, LAG_BUFFER - 1)
    q_obs = qbuf[(t - lag) % LAG_BUFFER]
    tip_obs = kin.bucket_tip(q_obs)
    near = jnp.linalg.norm(tip_obs - cart[carry.phase]) < p.corner_cut_m
    phase = jnp.where(near & (carry.phase < 2), carry.phase + 1, carry.phase)
    target = joints[phase]
    err = target - q_obs
    amax = jnp.asarray([spec.MAX_ACCEL[j] for j in spec.JOINTS], jnp.float32)
    brake = BRAKE_BELIEF * (1.0 + p.overshoot) * amax
    rate = jnp.minimum(_gains(p.overshoot) * jnp.abs(err), jnp.sqrt(2.0 * brake * jnp.abs(err)))
    setpoint = jnp.clip(jnp.sign(err) * rate / vmax, -p.speed, p.speed)
    rho = jnp.exp(-2.0 * jnp.pi * p.jerk_bandwidth_hz * dt)
    noise = rho * carry.noise + jnp.sqrt(1.0 - rho * rho) * p.jerk_amplitude * jax.random.normal(k_noise, (4,))
    start_pause = jax.random.uniform(k_pause) < p.hesitation_rate_hz * dt
    pause_len = jax.random.exponential(k_len) * p.hesitation_s / dt
    pause = jnp.where(carry.pause > 0, carry.pause - 1.0, jnp.where(start_pause, pause_len, 0.0))
    hands_on = (pause <= 0) & ~carry.done
    action = jnp.where(hands_on, jnp.clip(setpoint + noise, -1.0, 1.0), 0.0)
    state = env.step(carry.env, action)
    valid = ~carry.done
    length = carry.length + valid.astype(jnp.int32)
    cap = jnp.minimum(p.patience_steps, max_steps)
    # a diverged simulation (the env's physics_failure guard) ends the session; make_dataset drops it
    failed = state.info["physics_failure"] > 0 if "physics_failure" in state.info else jnp.zeros((), bool)
    finished = ((state.terminated > 0) & (length >= ds.MIN_STEPS)) | (length >= cap) | failed
    new = _Carry(state, qbuf, phase, noise, pause, carry.done | finished, length)
    rec = dict(state.info)
    rec["action"] = action
    rec["q"] = jnp.where(failed, q_now, env.joint_angles(state))
    rec["phase"] = phase.astype(jnp.float32)
    rec["valid"] = valid
    return new, rec


#: Steps per compiled chunk of the session loop (see :func:`run_sessions`).
CHUNK = 100


def _runner(env_config, max_steps: int, engine=None):
    from jaxprior.envs.excavator.engine import EngineParams

    engine = engine if engine is not None else EngineParams()  # one compiled runner for "default" and its value
    cache_key = (env_config, max_steps, engine)
    if cache_key in _RUNNERS:
        return _RUNNERS[cache_key]
    env = _get_env(env_config, engine)
    step = jax.vmap(
        lambda p, c, w, cr, t, k: _operator_step(env, p, c, w, cr, t, k, max_steps), in_axes=(0, 0, 0, 0, None, 0)
    )

    def init(params: OperatorParams, key):
        n = params.skill.shape[0]
        env0 = jax.vmap(env.reset)(jax.random.split(key, n))
        q0 = jnp.broadcast_to(jnp.asarray(env.start_q, jnp.float32), (n, 4))
        return _Carry(
            env=env0,
            qbuf=jnp.broadcast_to(q0[:, None, :], (n, LAG_BUFFER, 4)),
            phase=jnp.zeros((n,), jnp.int32),
            noise=jnp.zeros((n, 4), jnp.float32),
            pause=jnp.zeros((n,), jnp.float32),
            done=jnp.zeros((n,), bool),
            length=jnp.zeros((n,), jnp.int32),
        )

    def chunk(params: OperatorParams, carry: _Carry, t0, key):
        n = params.skill.shape[0]
        cart, joints = operator_plan(env, params)

        def body(carry, t):
            keys = jax.random.split(jax.random.fold_in(key, t), n)
            return step(params, cart, joints, carry, t, keys)

        carry, recs = jax.lax.scan(body, carry, t0 + jnp.arange(CHUNK, dtype=jnp.int32))
        return carry, jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), recs)  # (n, CHUNK, ...)

    fns = (jax.jit(init), jax.jit(chunk))
    _RUNNERS[cache_key] = fns
    return fns


def run_sessions(
    params: OperatorParams, key, *, max_steps: int = ds.MAX_STEPS, env_config=None, on_progress=None, engine=None
) -> dict[str, np.ndarray]:
    """Runs every operator of ``params`` for one session on the MJX excavator.

    The operators are ``vmap``-ed inside a jitted ``lax.scan`` over steps.  Each session is a single
    episode from the env's reset (no auto-reset) that ends at the first step where the env terminates
    (goal reached) once at least 48 steps are recorded, or at the operator's ``patience_steps``
    (clipped to ``max_steps``); steps after the end are simulated with zero set-points and masked.

    Deviation from "one scan over all steps": the scan runs in compiled chunks of :data:`CHUNK` steps
    whose carry the host passes on, so that the loop stops as soon as every session has ended (most
    populations end well before ``max_steps``) and ``on_progress(steps_done)`` can report between
    chunks.  (An in-scan ``jax.debug.callback`` for the progress bar deadlocked the MJX rollout on the
    CPU backend of jax 0.10.2.)  The results are identical to one long scan: the per-step keys are
    ``fold_in(key, t)`` of the global step ``t``.

    ``engine``: the :class:`~jaxprior.envs.excavator.engine.EngineParams` of the excavator (default: the
    calibrated engine; :func:`engine_params` gives each population's).

    Returns numpy arrays: every env info key with shape ``(n, T)``; ``action`` and ``q`` (joint
    angles after the step) ``(n, T, 4)``; ``phase`` (waypoint index); ``valid`` ``(n, T)`` bool;
    ``length`` ``(n,)`` int; ``dt`` (seconds per step).  ``T >= max(length)`` is the number of steps
    simulated (a multiple of :data:`CHUNK`, at most ``max_steps`` rounded up to one).
    """
    if not isinstance(params, OperatorParams):
        raise TypeError(f"run_sessions: params must be OperatorParams, got {type(params).__name__}")
    if not isinstance(max_steps, (int, np.integer)) or not ds.MIN_STEPS <= max_steps <= ds.MAX_STEPS:
        raise ValueError(f"run_sessions: max_steps must be an integer in [{ds.MIN_STEPS}, {ds.MAX_STEPS}], got {max_steps!r}")
    shapes = {f: np.shape(getattr(params, f)) for f in _FIELDS}
    bad = {f: s for f, s in shapes.items() if s != (params.n,)}
    if bad:
        raise ValueError(f"run_sessions: every OperatorParams field must have shape ({params.n},), got {bad}")
    init, chunk = _runner(env_config, int(max_steps), engine)
    if isinstance(key, (int, np.integer)):
        key = jax.random.key(int(key))
    k_reset, k_run = jax.random.split(key)
    carry = init(params, k_reset)
    parts = []
    t0 = 0
    while t0 < max_steps:
        carry, recs = chunk(params, carry, jnp.asarray(t0, jnp.int32), k_run)
        parts.append(jax.tree.map(np.asarray, recs))
        t0 += CHUNK
        if on_progress is not None:
            on_progress(min(t0, int(max_steps)))
        if bool(np.all(np.asarray(carry.done))):
            break
    out = {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
    out["length"] = np.asarray(carry.length, np.int64)
    out["dt"] = np.asarray(_get_env(env_config, engine).dt)
    return out


def session_columns(runs: Mapping[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    """The dataset columns (:data:`dataset.SESSION_COLUMNS` + extras) of operator ``i`` of ``runs``.

    Maps the env's info keys to the format's names (the env's ``engine_power_kw`` is the format's
    ``current_power_kw``); counters are the per-step increments; ``time_s = (t + 1) dt``.
    """
    n_steps = int(runs["length"][i])
    cols: dict[str, np.ndarray] = {"step": np.arange(n_steps), "time_s": (np.arange(n_steps) + 1) * float(runs["dt"])}
    for name in (*ds.FEATURE_COLUMNS, *events.COUNTERS, "bucket_goal_distance"):
        src = _COLUMN_FROM_INFO.get(name, name)
        if src not in runs:
            raise KeyError(
                f"session_columns: dataset column {name!r} needs env info key {src!r}, which the env does not "
                f"provide (it has {sorted(k for k in runs if np.ndim(runs[k]) == 2)})"
            )
        cols[name] = runs[src][i, :n_steps]
    for name in events.COUNTERS:
        cols[name] = np.rint(cols[name]).astype(np.int64)
    for name in _EXTRA_INFO_COLUMNS:
        if name in runs:
            cols[name] = runs[name][i, :n_steps]
    for j, joint in enumerate(spec.JOINTS):
        cols[f"setpoint_{joint}"] = runs["action"][i, :n_steps, j]
        cols[f"joint_{joint}_rad"] = runs["q"][i, :n_steps, j]
    return cols


def make_dataset(
    out_dir,
    *,
    operators: int = 40,
    seed: int = 0,
    progress: bool = True,
    max_steps: int = ds.MAX_STEPS,
    env_config=None,
    skill=None,
    calibration: str = DEFAULT_CALIBRATION,
) -> ds.Dataset:
    """Simulates ``operators`` sessions and writes them as a dataset directory; returns it loaded.

    Writes ``out_dir/operator_NNN.csv`` (one per operator, :func:`dataset.write_session`),
    ``out_dir/index.csv`` (:func:`dataset.write_index`) and ``out_dir/operators.json`` (each
    operator's parameters, for analysis; not a CSV so the loader ignores it), then reloads the
    directory with :func:`dataset.load_dataset`, which re-checks every file against the index.
    ``calibration`` names the population (:data:`CALIBRATIONS`): its parameter ranges and engine; the name, the
    engine constants and the ranges are written into ``operators.json``, where ``reward train`` checks them
    (:func:`jaxprior.reward.experiment.check_population`).
    A session whose simulation diverged (the env's ``physics_failure`` guard; 1 of 200 operators of seed 1
    before the guard existed) is not written: it is listed under ``dropped_physics_failure`` in
    ``operators.json`` and reported on stderr.
    """
    from jaxprior.core.reporting import progress as progress_bar

    out_dir = Path(out_dir)
    params = sample_population(operators, seed, skill=skill, calibration=calibration)
    engine = engine_params(calibration)
    bar = progress_bar(int(max_steps), desc="operators", unit="step", disable=None if progress else True)
    last = [0]

    def on_progress(done: int):
        bar.update(done - last[0])
        last[0] = done

    try:
        runs = run_sessions(params, jax.random.key(seed), max_steps=max_steps, env_config=env_config,
                            on_progress=on_progress, engine=engine)
        bar.update(int(max_steps) - last[0])
    finally:
        bar.close()
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    dropped = []
    for i in range(operators):
        sid = f"operator_{i:03d}"
        if "physics_failure" in runs and np.any(runs["physics_failure"][i, : int(runs["length"][i])] > 0):
            dropped.append(sid)  # the simulation diverged: no trustworthy session to write
            continue
        cols = session_columns(runs, i)
        ds.write_session(out_dir, sid, cols)
        rows.append(ds.summarize(sid, cols))
    ds.write_index(out_dir, rows)
    with open(out_dir / "operators.json", "w", encoding="utf-8") as f:
        json.dump({"seed": seed, "max_steps": int(max_steps), "calibration": calibration,
                   "engine": dataclasses.asdict(engine), "parameter_ranges": dict(parameter_ranges(calibration)),
                   "params": params.as_dict(), "dropped_physics_failure": dropped}, f, indent=1)
    if dropped:
        print(f"make_dataset: dropped {len(dropped)} of {operators} sessions whose simulation diverged "
              f"(physics_failure): {', '.join(dropped)}", file=sys.stderr)
    return ds.load_dataset(out_dir)


def dataset_summary(dataset: ds.Dataset) -> dict[str, float]:
    """Sessions, experts, score range and mean length of a loaded dataset."""
    scores = np.asarray([r.score for r in dataset.index.values()])
    steps = np.asarray([r.steps for r in dataset.index.values()])
    return {
        "sessions": len(dataset.index),
        "experts": len(dataset.expert_ids),
        "score_min": float(scores.min()),
        "score_max": float(scores.max()),
        "score_mean": float(scores.mean()),
        "mean_steps": float(steps.mean()),
        "min_steps": int(steps.min()),
        "max_steps": int(steps.max()),
    }


# --------------------------------------------------------------------------------------------------
# A person driving with a command file
# --------------------------------------------------------------------------------------------------


def parse_commands(path_or_lines) -> np.ndarray:
    """Reads a command file into per-step set-points ``(T, 4)`` (swing, boom, stick, bucket).

    Format: UTF-8 text, one command per line, ``steps swing boom stick bucket`` separated by spaces,
    tabs or commas.  ``steps`` is a positive integer: the four set-points (numbers in [-1, 1], the env's
    action, see :mod:`jaxprior.envs.excavator.env`) are held for that many 60 Hz steps, so a line can be
    one step or a whole segment.  ``#`` starts a comment (to the end of the line); blank lines are
    skipped.  Example::

        # lift, swing right, lower
        30   0.0  0.6  0.0  0.0
        90  -0.8  0.0  0.0  0.0
        60   0.0 -0.5  0.2  0.0

    ``path_or_lines`` is a path (str / ``os.PathLike``) or an iterable of lines.  A malformed line
    raises ``ValueError`` naming the file (``<lines>`` for an iterable) and the line number.
    """
    if isinstance(path_or_lines, (str, os.PathLike)):
        source = str(path_or_lines)
        try:
            lines = Path(path_or_lines).read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as err:
            raise ValueError(f"{source}: cannot read the command file ({type(err).__name__}: {err})") from err
    else:
        source = "<lines>"
        lines = list(path_or_lines)
    segments = []
    total = 0
    for no, raw in enumerate(lines, start=1):
        if not isinstance(raw, str):
            raise ValueError(f"{source}: line {no}: expected a text line, got {type(raw).__name__}")
        text = raw.split("#", 1)[0].replace(",", " ").strip()
        if not text:
            continue
        fields = text.split()
        if len(fields) != 5:
            raise ValueError(
                f"{source}: line {no}: expected 5 fields 'steps swing boom stick bucket', got {len(fields)}: {raw.strip()!r}"
            )
        try:
            steps = int(fields[0])
        except ValueError:
            raise ValueError(f"{source}: line {no}: steps {fields[0]!r} is not a positive integer") from None
        if steps < 1:
            raise ValueError(f"{source}: line {no}: steps {steps} is not a positive integer")
        try:
            values = [float(v) for v in fields[1:]]
        except ValueError:
            raise ValueError(f"{source}: line {no}: set-points {fields[1:]} are not all numbers") from None
        for joint, v in zip(spec.JOINTS, values):
            if not (math.isfinite(v) and -1.0 <= v <= 1.0):
                raise ValueError(f"{source}: line {no}: {joint} set-point {v} is outside [-1, 1]")
        total += steps
        if total > ds.MAX_STEPS:
            raise ValueError(f"{source}: line {no}: the commands reach {total} steps; a session has at most {ds.MAX_STEPS}")
        segments.append(np.repeat(np.asarray([values], np.float32), steps, axis=0))
    if total < ds.MIN_STEPS:
        raise ValueError(f"{source}: the commands give {total} steps; a session needs at least {ds.MIN_STEPS}")
    return np.concatenate(segments, 0)


_REPLAYS: dict[Any, Any] = {}


def _replayer(env_config):
    if env_config in _REPLAYS:
        return _REPLAYS[env_config]
    env = _get_env(env_config)

    def replay(actions, key):
        def body(state, a):
            state = env.step(state, a)
            rec = dict(state.info)
            rec["terminated"] = state.terminated
            rec["q"] = env.joint_angles(state)
            return state, rec

        _, recs = jax.lax.scan(body, env.reset(key), actions)
        return recs

    _REPLAYS[env_config] = jax.jit(replay)
    return _REPLAYS[env_config]


def drive_from_commands(path_or_lines, out_dir, session_id: str, *, env_config=None, seed: int = 0) -> ds.Session:
    """Drives the MJX excavator with a command file and writes the session in the dataset format.

    The commands (:func:`parse_commands` documents the file) are applied one per 60 Hz step from the
    env's reset; the session ends at the last command or, earlier, at the first step at which the env
    terminates (goal reached) once 48 steps are recorded.  The file ``out_dir/<session_id>.csv`` is
    written with :func:`dataset.write_session` (same columns as :func:`make_dataset`'s sessions, so
    ``reward score`` can rate it) and read back with :func:`dataset.load_session`.  The rollout is
    padded to a multiple of 250 steps so that files of similar length share one compilation.
    """
    actions = parse_commands(path_or_lines)
    n = actions.shape[0]
    padded = int(math.ceil(n / 250.0) * 250)
    acts = np.zeros((padded, 4), np.float32)
    acts[:n] = actions
    recs = jax.block_until_ready(_replayer(env_config)(jnp.asarray(acts), jax.random.key(seed)))
    recs = {k: np.asarray(v) for k, v in recs.items()}
    term = np.flatnonzero((recs["terminated"][:n] > 0) & (np.arange(n) + 1 >= ds.MIN_STEPS))
    length = int(term[0]) + 1 if term.size else n
    runs = {k: v[None] for k, v in recs.items()}
    runs["action"] = acts[None]
    runs["length"] = np.asarray([length])
    runs["dt"] = np.asarray(_get_env(env_config).dt)
    cols = session_columns(runs, 0)
    path = ds.write_session(out_dir, session_id, cols)
    return ds.load_session(path)
