"""The open MJX excavator environment of thesis chapter 2 (the manoeuvring task of Fig. 2.2).

:class:`ExcavatorEnv` implements jaxprior's :class:`~jaxprior.core.env.Env` protocol (pure
``reset(key)``/``step(state, action)``, ``jit``/``vmap``-able over thousands of worlds);
:class:`BraxExcavatorEnv` exposes the same simulation as a ``brax.envs.base.Env``.

**Task** (thesis §2.2.5, Table 2.5): the bucket starts at a fixed pose and must be brought to a goal
9.96 m away (see :class:`~jaxprior.envs.excavator.spec.Course` for how the thesis' points are
re-expressed in the excavator's base frame) past poles carrying tennis balls and barrels.  An episode
*terminates* when the bucket teeth are within ``goal_tolerance`` of the goal ("terminating when the
excavator reached the goal") and is truncated after :data:`EPISODE_LENGTH` = 280 steps (the thesis'
"maximum of 280 steps per episode"; the truncation itself is applied by
:func:`jaxprior.core.env.vec_step`, the gymnasium adapter or Brax's ``EpisodeWrapper``).

**Actions** (thesis §2.2.4: "a continuous 4-dimensional vector within a range of [-1,1], which
represents the set-points for each actuator"): set-points for (swing, boom, stick, bucket) - the
thesis lists them in the order bucket, stick, boom, swing (Fig. 2.2, a_1..a_4); we use the kinematic
order.  Negative values move a joint in its negative direction (swing right, boom down, stick in,
bucket curl).  Each set-point ``a`` commands a joint velocity ``a * v_max`` (:data:`spec.MAX_RATE`;
swing 11.25 rpm).  The hydraulics respond with a first-order lag (time constants
:data:`spec.HYDRAULIC_TAU`) whose rate of change is limited (:data:`spec.MAX_ACCEL`); the resulting
velocity reference ``v_ref`` is integrated into a position reference ``q_ref``, and a position servo
with velocity feed-forward, ``τ = kp (q_ref - q) + kv (v_ref - q̇)`` plus the arm's weight (MuJoCo
position actuators + actuator-level gravity compensation), holds the joint like a hydraulic cylinder
with closed valves.  ``q_ref`` stays inside the joint ranges (minus 0.01 rad) and within
``min(1.5 τ_max / kp, 0.1 rad)`` of ``q`` (anti wind-up: a stalled cylinder stores no "debt" of motion
beyond what reaches its relief torque; for the bucket the 0.1 rad cap limits the static push to
~70 kN·m, below its 238 kN·m relief torque).  Joint
torques saturate at the relief limits :data:`spec.TORQUE_LIMIT`.  Control runs at 60 Hz (the thesis'
simulator rate), the physics at 240 Hz (4 substeps).  The thesis' released code stepped its simulator
5 frames per action (``frames_per_step=5`` here gives the same 12 Hz agent rate).

**Observation** (Table 2.4 lists linear position and angular velocity of swing, boom, stick and bucket
and the linear velocity of boom, stick and bucket; §2.2.4 gives 19 values).  Ours, in SI units:

=======  ========================================================================================
index    value
=======  ========================================================================================
0-3      joint angles (rad): swing, boom, stick, bucket - the "linear position" of each actuator
         (the angles fix the linkage, and cylinder strokes are monotone functions of them)
4-7      joint angular velocities (rad/s), same order
8-10     linear velocity (m/s, base frame) of the boom tip (stick pin)
11-13    linear velocity of the stick tip (bucket pin)
14-16    linear velocity of the bucket tip (teeth)
17       normalised distance to the goal ``‖G - B_L‖ / ‖G - B_0‖`` (``= 1 - R_G`` before clipping)
18       azimuth of the goal seen from the swing axis minus that of the bucket tip (rad, wrapped to
         (-π, π]): how far, and which way, the machine still has to swing
=======  ========================================================================================

The first 17 follow Table 2.4; the two goal-relative terms complete the 19 (the table has no goal
term, but the policy must know where the goal is; two scalars - a distance and the swing still to
go - are the smallest set that says how far and in which direction, with the joint angles giving the
rest).

**Reward**: the task reward R_G of Eq. 2.7, made scale-free by the start-goal distance,
``R_G = 1 - ‖G - B_L‖ / ‖G - B_0‖`` (0 at the start, 1 at the goal; the thesis' un-normalised
``1 - ‖G - B_L‖`` is negative for every bucket more than 1 m from a 10 m-away goal), floored at
``reward_floor`` (-1, a bucket twice as far as at the start).  ``B_L`` is the bucket teeth position.
``task_reward="thesis"`` gives Eq. 2.7 itself divided by the constant ``‖G - B_0‖``, ``(1 - ‖G - B_L‖) / ‖G - B_0‖``
(the same optimal policy as the printed reward).  ``task_reward="literal"`` is Eq. 2.7 as printed,
``R_G = 1 - ‖G - B_L‖`` in metres, not floored (about -9 at the start; ``reward_floor`` does not apply).  The
normalised and thesis forms differ by a constant per step, which
matters because reaching the goal ends the episode: the normalised form pays for every step closer than
the start, so ending there forfeits the rest of the episode's reward, while the thesis' form is negative
beyond 1 m from the goal, so ending the episode early pays (a physics failure, which also ends it, too).
In our PPO the normalised form learned much faster (docs/results/ch2_task_budget_20261218.md), and under it a
trained policy stops short of the goal; ``goal_terminates=False`` (a deviation) lets the episode run on at
the goal, where R_G is highest, so that incentive is gone (the trained policy still stopped 0.8 m short).
``goal_bonus`` (a deviation, 0 by default) keeps the termination and pays a reward on the step that ends
the episode at the goal; ``R_G(goal) / (1 - γ)`` makes the goal an absorbing state that keeps paying its
reward, so reaching it is worth at least as much as hovering anywhere outside the tolerance.
Dynamics and safety rewards (Eq. 2.8-2.9) are added by reward hooks from ``EnvState.info``.

**Infraction counters** (Table 2.2 and the environment collision of Table 2.3; names from
:data:`jaxprior.envs.excavator.events.COUNTERS`).  All are *events*, never frames of contact.  A *contact
event* between the arm (boom outer segment, stick, bucket) and an object starts when, at any physics
substep of the control step, their geoms interpenetrate (signed distance < 0, i.e. the contact
solver is pushing) and the pair was not already in contact; it ends when, at the end of a control
step, the pair is more than ``touch_release`` (2 cm) apart - the hysteresis keeps a scraping or
chattering contact one event.

* ``poles_touched``: contact events between the arm and a pole (its capsule).
* ``barrels_touched``: contact events between the arm and a barrel.
* ``equipment_collisions``: contact events between the arm and *any* course object - pole, barrel or
  tennis ball ("the number of times the excavator collided with any object"; in the thesis'
  simulator this is the machine's own collision counter, distinct from the per-object counters, so a
  pole touch also counts here).
* ``poles_fell``: a pole's axis tilts more than ``tip_over_deg`` (45°) from vertical; once per pole.
* ``barrels_knocked``: a barrel tilts more than ``tip_over_deg``; once per barrel.
* ``balls_knocked``: a tennis ball's centre is more than ``ball_knock_distance`` (10 cm) from its
  resting point on top of its pole (which moves with the pole); once per ball.
* ``environment_collisions``: contact events between the arm and the ground (Table 2.3: "arm or
  bucket into the ground"); any arm part touching the ground counts as one ongoing event.

``bucket_self_contact`` (Table 2.1, "number of times the bucket touches the tracks or body") counts
contact events between the bucket and the tracks, the house front or the cab.

**Info** (fixed keys, every step, also at reset): for each counter name ``c`` of ``COUNTERS`` and for
``bucket_self_contact``, ``c`` is this step's increment and ``total_c`` the count since the episode
start; ``score`` is the running Table 2.2 score ``max(-100, Σ penalty_c total_c)``; the engine features
of :data:`engine.ENGINE_KEYS` (see :mod:`.engine`: the default engine is calibrated to Table 2.6's expert
column, ``ExcavatorEnv(engine=EngineParams.uncalibrated())`` is the earlier one); ``bucket_angle_deg`` (elevation of the bucket's
pin-to-teeth line, positive with the teeth above the pin), ``bucket_height_m`` (teeth height above the
ground); ``track_pressure_{fl,fr,rl,rr}_kpa`` (see :func:`track_pressures`); ``bucket_goal_distance``,
``start_goal_distance``, ``task_reward`` and ``success``.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import warnings
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core.config import ConfigError, field, validate
from jaxprior.core.env import EnvState
from jaxprior.envs.excavator import engine as eng
from jaxprior.envs.excavator import kinematics as kin
from jaxprior.envs.excavator import mjcf, spec
from jaxprior.envs.excavator import events
from jaxprior.envs import cphysics
from jaxprior.envs.quiet_imports import quiet_import

#: The thesis' time limit: "Each RL policy was run for a maximum of 280 steps per episode" (§2.2.5).
EPISODE_LENGTH = 280
#: Simulator frame rate (thesis §2.2.2: physics and rendering at 60 Hz).
FRAME_HZ = 60.0

SELF_CONTACT = "bucket_self_contact"
EXTRA_COUNTERS = (SELF_CONTACT,)
TRACK_KEYS = ("track_pressure_fl_kpa", "track_pressure_fr_kpa", "track_pressure_rl_kpa", "track_pressure_rr_kpa")
OBSERVATION_SIZE = 19
ACTION_SIZE = 4
_BIG = 1e3
ctypes_double4 = ctypes.c_double * 4
ctypes_int4 = ctypes.c_int * 4


@dataclasses.dataclass(frozen=True)
class ExcavatorConfig:
    """Settings of :class:`ExcavatorEnv` (the defaults are the thesis' task)."""

    episode_length: int = field(EPISODE_LENGTH, doc="Time limit in env steps (thesis: 280).", low=1)
    frames_per_step: int = field(1, doc="60 Hz simulator frames per env step (1: 60 Hz control; thesis code: 5).", low=1)
    substeps: int = field(4, doc="Physics steps per 60 Hz frame (dt = 1/(60*substeps); 4 -> 1/240 s; >= 2 keeps the servos stable).", low=2)
    goal_tolerance: float = field(0.3, doc="Bucket-teeth distance to the goal (m) that ends the episode.", low=0.0)
    goal_terminates: bool = field(True, doc="Reaching the goal ends the episode (thesis); false: the episode runs "
                                  "to its time limit, and success is read where it ends (no reward forfeited "
                                  "by ending at the goal).")
    goal_bonus: float = field(0.0, doc="Reward added on the step that ends the episode at the goal (needs goal_terminates); "
                              "1/(1 - gamma) x R_G at the goal makes the goal absorbing: ending there pays what staying "
                              "would, so hovering outside the tolerance does not pay more (a deviation; 0 = the thesis).",
                              low=0.0)
    reset_noise: float = field(0.0, doc="Uniform noise (rad) on the start joint angles; 0 = the thesis' fixed start.", low=0.0)
    touch_release: float = field(0.02, doc="Separation (m) that ends a contact event (hysteresis).", low=0.0)
    tip_over_deg: float = field(45.0, doc="Tilt from vertical (deg) at which a pole fell / a barrel is knocked.", low=0.0, high=90.0)
    ball_knock_distance: float = field(0.10, doc="Ball displacement (m) from its resting point that counts as knocked.", low=0.0)
    reward_floor: float = field(-1.0, doc="Lower clip of the task reward R_G (normalised and thesis forms; not literal).", high=0.0)
    task_reward: str = field("normalised", doc="R_G form: normalised = 1 - d/d0 (0 at the start, 1 at the goal); "
                             "thesis = (1 - d)/d0, Eq. 2.7's 1 - d divided by the constant d0 (same optimal policy "
                             "as the printed reward; negative until 1 m from the goal, so ending at the goal pays); "
                             "literal = 1 - d in metres, Eq. 2.7 as printed (not floored).",
                             choices=("normalised", "thesis", "literal"))
    physics: str = field("auto", doc="Physics engine: mujoco = MuJoCo's C engine on the host CPU (all worlds of a step in "
                         "one call, on every core), mjx = MJX (JAX, for accelerators; what the figures before "
                         "2026-12-25 used), auto = mujoco when JAX's default backend is the CPU, else mjx "
                         "(jaxprior/envs/cphysics.py).", choices=("auto", "mjx", "mujoco"))

    def __post_init__(self):
        validate(self)
        if self.goal_bonus and not self.goal_terminates:
            raise ConfigError(f"goal_bonus={self.goal_bonus} needs goal_terminates=true: it is paid on the step "
                              "that ends the episode at the goal")


@struct.dataclass
class ExcavatorState:
    """Inner state of one world (``EnvState.inner``)."""

    data: object  # mjx.Data
    q_ref: jax.Array  # (4,) position reference of the servos
    v_ref: jax.Array  # (4,) lagged, rate-limited velocity reference
    touching: jax.Array  # (n_objects,) 1.0 while a contact event with that object is ongoing
    ground_contact: jax.Array  # () ongoing arm-ground event
    self_contact: jax.Array  # () ongoing bucket-machine event
    down: jax.Array  # (n_objects,) latched: pole fell / barrel knocked / ball knocked
    totals: jax.Array  # (len(COUNTERS),) counts since the episode start
    self_total: jax.Array  # () bucket self-contacts since the episode start
    engine: eng.EngineState
    steps: jax.Array  # () env steps since the reset


def _contact(d):
    """MJX's contact arrays (``d._impl.contact`` in mujoco-mjx >= 3.3, ``d.contact`` before)."""
    impl = getattr(d, "_impl", None)
    return impl.contact if impl is not None and hasattr(impl, "contact") else d.contact


def _quat_rotate(q, v):
    """Rotate vector ``v`` by unit quaternion ``q = (w, x, y, z)``."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * jnp.cross(u, v)
    return v + w * t + jnp.cross(u, t)


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def track_pressures(com_xy, total_mass: float = spec.MACHINE_MASS) -> jax.Array:
    """Static ground pressure (kPa) at the track ends: front-left, front-right, rear-left, rear-right.

    A rigid undercarriage on uniformly elastic ground carrying the machine's weight at its centre of
    mass ``com_xy`` (base frame): the load splits between the tracks by the lever rule across the gauge,
    and along each track the pressure is linear (trapezoidal while the COM stays in the middle third
    of the contact length, triangular beyond, i.e. part of the track lifts).  Dynamic (inertial) loads
    and the reaction of the bucket on the ground are neglected; with the base welded to the world this
    is the natural static estimate of the Table 2.1 track pressures.
    """
    com_xy = jnp.asarray(com_xy, jnp.float32)
    weight = total_mass * 9.81
    gauge, length, width = spec.TRACK_GAUGE, spec.TRACK_CONTACT_LENGTH, spec.TRACK_SHOE_WIDTH
    frac_left = jnp.clip(0.5 + com_xy[..., 1] / gauge, 0.0, 1.0)
    ex = com_xy[..., 0]

    def ends(force):
        mean = force / (width * length)
        e = jnp.clip(ex, -length / 2 + 1e-3, length / 2 - 1e-3)
        k = 6.0 * e / length
        lin_front, lin_rear = mean * (1 + k), mean * (1 - k)
        tri = 2.0 * force / (3.0 * width * (length / 2 - jnp.abs(e)))
        front = jnp.where(jnp.abs(k) <= 1, lin_front, jnp.where(e > 0, tri, 0.0))
        rear = jnp.where(jnp.abs(k) <= 1, lin_rear, jnp.where(e < 0, tri, 0.0))
        return front / 1e3, rear / 1e3

    fl, rl = ends(weight * frac_left)
    fr, rr = ends(weight * (1.0 - frac_left))
    return jnp.stack([fl, fr, rl, rr], -1)


class ExcavatorEnv:
    """MJX excavator manoeuvring task (thesis §2.2); see the module docstring for every quantity."""

    observation_size = OBSERVATION_SIZE
    action_size = ACTION_SIZE
    discrete = False

    def __init__(
        self,
        config: Optional[ExcavatorConfig] = None,
        *,
        course: Optional[spec.Course] = None,
        engine: Optional[eng.EngineParams] = None,
    ):
        import mujoco

        mjx = quiet_import("mujoco.mjx")
        self.config = config or ExcavatorConfig()
        if not isinstance(self.config, ExcavatorConfig):
            raise TypeError(f"ExcavatorEnv: config must be an ExcavatorConfig, got {type(self.config).__name__}")
        self.course = course or spec.Course()
        self.engine_params = engine or eng.EngineParams()
        self.episode_length = self.config.episode_length
        self.xml = mjcf.excavator_xml(self.course)
        m = mujoco.MjModel.from_xml_string(self.xml)
        m.opt.timestep = 1.0 / (FRAME_HZ * self.config.substeps)
        self.mj_model = m
        self.physics_dt = float(m.opt.timestep)
        self.n_physics = self.config.frames_per_step * self.config.substeps
        self.dt = self.physics_dt * self.n_physics
        self.physics = cphysics.resolve(self.config.physics, "ExcavatorEnv")
        if self.physics == "mjx":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self.model = mjx.put_model(m, impl="jax")
        else:
            self.model = None
            self.worlds = cphysics.Worlds(m)
        self._mjx = mjx

        name = lambda obj, i: mujoco.mj_id2name(m, obj, i)  # noqa: E731
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in spec.JOINTS]
        self._qadr = np.asarray([m.jnt_qposadr[j] for j in jid], np.int32)
        self._dadr = np.asarray([m.jnt_dofadr[j] for j in jid], np.int32)
        self._lo = np.asarray([spec.JOINT_RANGE[j][0] for j in spec.JOINTS], np.float32)
        self._hi = np.asarray([spec.JOINT_RANGE[j][1] for j in spec.JOINTS], np.float32)
        self._lo = np.where(np.isfinite(self._lo), self._lo + 0.01, -1e6).astype(np.float32)
        self._hi = np.where(np.isfinite(self._hi), self._hi - 0.01, 1e6).astype(np.float32)
        order = spec.JOINTS
        self._vmax = np.asarray([spec.MAX_RATE[j] for j in order], np.float32)
        self._amax = np.asarray([spec.MAX_ACCEL[j] for j in order], np.float32)
        self._alpha = np.asarray([1.0 - math.exp(-self.physics_dt / spec.HYDRAULIC_TAU[j]) for j in order], np.float32)
        kp = np.asarray([spec.SERVO_KP[j] for j in order], np.float32)
        kv = np.asarray([spec.SERVO_KV[j] for j in order], np.float32)
        self._ff = kv / kp
        self._emax = np.minimum(1.5 * np.asarray([spec.TORQUE_LIMIT[j] for j in order]) / kp, 0.1).astype(np.float32)

        # objects: poles, then barrels, then balls
        poles, barrels = self.course.poles, self.course.barrels
        self.n_poles, self.n_barrels = len(poles), len(barrels)
        self._ball_pole = np.asarray([i for i, o in enumerate(poles) if o.ball], np.int32)
        self.n_balls = len(self._ball_pole)
        self.object_names = (
            [f"pole{i}" for i in range(self.n_poles)]
            + [f"barrel{i}" for i in range(self.n_barrels)]
            + [f"ball{i}" for i in range(self.n_balls)]
        )
        self.n_objects = len(self.object_names)
        bid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in self.object_names]
        self._obj_qadr = np.asarray([m.jnt_qposadr[m.body_jntadr[b]] for b in bid], np.int32)

        ngeom = m.ngeom
        gname = [name(mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(ngeom)]
        arm = {"boom_outer", "stick", "bucket_shell", "bucket_mid", "bucket_lip"}
        bucket = {"bucket_shell", "bucket_mid", "bucket_lip"}
        machine = {"track_left", "track_right", "house_front", "cab"}
        self._g_arm = np.asarray([n in arm for n in gname])
        self._g_bucket = np.asarray([n in bucket for n in gname])
        self._g_machine = np.asarray([n in machine for n in gname])
        self._g_ground = np.asarray([n == "ground" for n in gname])
        obj_of = {n: i for i, n in enumerate(self.object_names)}
        self._g_obj = np.asarray([obj_of.get(n, -1) for n in gname], np.int32)

        self._house_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "house")
        self._house_subtree_mass = float(m.body_subtreemass[self._house_body])
        self._penalties = jnp.asarray(events.penalty_vector())
        self._ci = {c: i for i, c in enumerate(events.COUNTERS)}

        # start pose and the template data every reset starts from
        self.start = np.asarray(self.course.start, np.float32)
        self.goal = np.asarray(self.course.goal, np.float32)
        self.start_q = np.asarray(kin.inverse_kinematics(self.start, self.course.start_bucket_elevation), np.float32)
        self.goal_q = np.asarray(kin.inverse_kinematics(self.goal, self.course.start_bucket_elevation), np.float32)
        if not bool(kin.within_limits(self.start_q, 0.02)):
            raise ValueError(f"ExcavatorEnv: the course start {self.course.start} is outside the arm's joint ranges")
        self.start_goal_distance = float(np.linalg.norm(self.goal - self.start))
        d = mujoco.MjData(m)
        d.qpos[self._qadr] = self.start_q
        d.ctrl[:] = self.start_q
        mujoco.mj_forward(m, d)
        if self.physics == "mujoco":
            self._data0 = self.worlds.data(d)
            self._c_tables(m, gname)
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                # Host (NumPy) leaves: a reset state built eagerly (e.g. by ``vec_reset``) is then made of
                # uncommitted arrays, like the outputs of a jitted step fed with it; device-committed leaves
                # here would make the second call of a jitted step miss jit's cache and compile again.
                self._data0 = jax.tree.map(np.asarray, mjx.put_data(m, d, impl="jax"))
        self._obj_rest = np.asarray(d.qpos, np.float32)[self._obj_qadr[:, None] + np.arange(7)]

    # ------------------------------------------------------------------ helpers
    def joint_angles(self, state: EnvState) -> jax.Array:
        return state.inner.data.qpos[self._qadr]

    def _arm(self, data):
        return data.qpos[self._qadr], data.qvel[self._dadr]

    def _obs(self, q, qd, tip):
        v = kin.tip_velocities(q, qd).reshape(-1)
        dist = jnp.linalg.norm(self.goal - tip)
        az = _wrap(jnp.arctan2(self.goal[1], self.goal[0]) - jnp.arctan2(tip[1], tip[0]))
        return jnp.concatenate([q, qd, v, jnp.stack([dist / self.start_goal_distance, az])]).astype(jnp.float32)

    def _distances(self, data):
        """Per-object arm distance, arm-ground and bucket-machine distances from MJX's contacts."""
        c = _contact(data)
        g1, g2, dist = c.geom1, c.geom2, c.dist
        arm1, arm2 = jnp.asarray(self._g_arm)[g1], jnp.asarray(self._g_arm)[g2]
        other = jnp.where(arm1, g2, g1)
        with_arm = arm1 | arm2
        obj = jnp.where(with_arm, jnp.asarray(self._g_obj)[other], -1)
        d_obj = jax.ops.segment_min(
            jnp.where(obj >= 0, dist, _BIG), jnp.maximum(obj, 0), num_segments=self.n_objects
        )
        d_obj = jnp.minimum(d_obj, _BIG)
        ground = with_arm & jnp.asarray(self._g_ground)[other]
        d_ground = jnp.min(jnp.where(ground, dist, _BIG))
        b1, b2 = jnp.asarray(self._g_bucket)[g1], jnp.asarray(self._g_bucket)[g2]
        m1, m2 = jnp.asarray(self._g_machine)[g1], jnp.asarray(self._g_machine)[g2]
        d_self = jnp.min(jnp.where((b1 & m2) | (b2 & m1), dist, _BIG))
        return d_obj, d_ground, d_self

    def _features(self, data, q, tip):
        com = data.subtree_com[self._house_body]
        m_up, m_base = self._house_subtree_mass, spec.BASE_MASS
        com_xy = (m_up * com[:2] + m_base * jnp.asarray(spec.BASE_COM[:2])) / (m_up + m_base)
        tp = track_pressures(com_xy, m_up + m_base)
        out = {k: tp[i] for i, k in enumerate(TRACK_KEYS)}
        out["bucket_angle_deg"] = jnp.degrees(kin.bucket_elevation(q))
        out["bucket_height_m"] = tip[2]
        return out

    def _info(self, state: ExcavatorState, inc: jax.Array, self_inc, engine_out: dict, tip, feats) -> dict:
        info = {}
        for c, i in self._ci.items():
            info[c] = inc[i]
            info[f"total_{c}"] = state.totals[i]
        info[SELF_CONTACT] = self_inc
        info[f"total_{SELF_CONTACT}"] = state.self_total
        info["score"] = jnp.maximum(events.SCORE_FLOOR, jnp.sum(self._penalties * state.totals))
        info.update(engine_out)
        info.update(feats)
        dist = jnp.linalg.norm(self.goal - tip)
        info["bucket_goal_distance"] = dist
        info["start_goal_distance"] = jnp.asarray(self.start_goal_distance, jnp.float32)
        info["task_reward"] = self._reward(dist)
        info["success"] = (dist < self.config.goal_tolerance).astype(jnp.float32)
        return {k: jnp.asarray(v, jnp.float32) for k, v in info.items()}

    def _reward(self, dist):
        if self.config.task_reward == "literal":  # Eq. 2.7 as printed: metres, no floor
            return 1.0 - dist
        d0 = self.start_goal_distance
        r = 1.0 - dist / d0 if self.config.task_reward == "normalised" else (1.0 - dist) / d0
        return jnp.maximum(r, self.config.reward_floor)

    def _mjx_physics(self, s: ExcavatorState, v_cmd):
        """The physics of a control step on MJX: ``n_physics`` substeps of servo law + ``mjx.step``."""
        dt = self.physics_dt
        lo, hi = jnp.asarray(self._lo), jnp.asarray(self._hi)

        def substep(carry, _):
            data, q_ref, v_ref, d_obj_min, d_ground_min, d_self_min, power, _last = carry
            dv = jnp.clip(self._alpha * (v_cmd - v_ref), -self._amax * dt, self._amax * dt)
            v_ref = v_ref + dv
            q = data.qpos[self._qadr]
            q_ref = jnp.clip(q_ref + v_ref * dt, q - self._emax, q + self._emax)
            q_ref = jnp.clip(q_ref, lo, hi)
            pushing_out = ((q_ref >= hi) & (v_ref > 0)) | ((q_ref <= lo) & (v_ref < 0))
            v_ff = jnp.where(pushing_out, 0.0, v_ref)
            data = data.replace(ctrl=q_ref + self._ff * v_ff)
            data = self._mjx.step(self.model, data)
            d_obj, d_ground, d_self = self._distances(data)
            joint_power = data.qfrc_actuator[self._dadr] * data.qvel[self._dadr]
            # [driving, overrunning] joint power: the engine charges the two differently (engine.engine_step)
            power = power + jnp.stack([jnp.sum(jnp.maximum(joint_power, 0.0)), jnp.sum(jnp.maximum(-joint_power, 0.0))])
            return (
                data,
                q_ref,
                v_ref,
                jnp.minimum(d_obj_min, d_obj),
                jnp.minimum(d_ground_min, d_ground),
                jnp.minimum(d_self_min, d_self),
                power,
                (d_obj, d_ground, d_self),
            ), None

        big = jnp.asarray(_BIG, jnp.float32)
        far = jnp.full((self.n_objects,), _BIG, jnp.float32)
        init = (s.data, s.q_ref, s.v_ref, far, big, big, jnp.zeros((2,), jnp.float32), (far, big, big))
        (data, q_ref, v_ref, d_obj_min, d_ground_min, d_self_min, power, last), _ = jax.lax.scan(
            substep, init, None, length=self.n_physics
        )
        return data, q_ref, v_ref, d_obj_min, d_ground_min, d_self_min, power, last


    def _c_tables(self, m, gname):
        """Constants of the C kernel (``cphysics.c``): the servo law's, geom classes, candidate pairs."""
        a = cphysics.ExcavatorArgs()
        a.n_physics, a.dt = self.n_physics, self.physics_dt
        for name, v in (("alpha", self._alpha), ("amax", self._amax), ("emax", self._emax), ("ff", self._ff),
                        ("lo", self._lo), ("hi", self._hi)):
            setattr(a, name, (ctypes_double4)(*np.asarray(v, np.float64)))
        a.qadr, a.dadr = (ctypes_int4)(*self._qadr.tolist()), (ctypes_int4)(*self._dadr.tolist())
        a.n_objects = self.n_objects
        self._c_keep = [np.ascontiguousarray(x, np.int32) for x in
                        (self._g_arm, self._g_obj, self._g_ground, self._g_bucket, self._g_machine)]
        a.g_arm, a.g_obj, a.g_ground, a.g_bucket, a.g_machine = (k.ctypes.data for k in self._c_keep)
        # geom pairs MuJoCo collides (contype/conaffinity, <exclude>, not the same or a parent body) whose
        # separation ends an ongoing event: arm-object (slot = object), arm-ground (n_objects), bucket-machine
        excluded = {(int(s) >> 16, int(s) & 0xFFFF) for s in m.exclude_signature}
        pairs = []
        for g1 in np.flatnonzero(self._g_arm):
            for g2 in range(m.ngeom):
                if self._g_arm[g2]:
                    continue
                b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
                if b1 == b2 or m.body_parentid[b1] == b2 or m.body_parentid[b2] == b1:
                    continue
                if (min(b1, b2), max(b1, b2)) in excluded:
                    continue
                if not ((m.geom_contype[g1] & m.geom_conaffinity[g2]) or (m.geom_contype[g2] & m.geom_conaffinity[g1])):
                    continue
                if self._g_obj[g2] >= 0:
                    pairs.append((int(self._g_obj[g2]), g1, g2))
                if self._g_ground[g2]:
                    pairs.append((self.n_objects, g1, g2))
                if self._g_bucket[g1] and self._g_machine[g2]:
                    pairs.append((self.n_objects + 1, g1, g2))
        self._c_pairs = np.ascontiguousarray(np.asarray(pairs, np.int32).reshape(-1, 3))
        a.n_pairs, a.pairs = len(pairs), self._c_pairs.ctypes.data
        a.distmax = max(1.0, 2.0 * self.config.touch_release)
        self._c_args = a

    def _c_physics(self, s: ExcavatorState, v_cmd):
        """The physics of a control step on MuJoCo's C engine: the same servo law and substeps, in ``cphysics.c``.

        Returns what :meth:`_mjx_physics` does; the penetration minima come from each substep's contacts and
        the last separations are computed (``mj_geomDistance``) only for the pairs whose event is ongoing,
        the only ones whose release they decide (elsewhere a far value, with the same events).
        """
        w, n_obj = self.worlds, self.n_objects
        f32 = jnp.float32
        shapes = {
            "raw": jax.ShapeDtypeStruct((2 * w.nstate,), jnp.uint32),
            "qpos": jax.ShapeDtypeStruct((w.nq,), f32),
            "qvel": jax.ShapeDtypeStruct((w.nv,), f32),
            "com": jax.ShapeDtypeStruct((w.nbody, 3), f32),
            "q_ref": jax.ShapeDtypeStruct((4,), f32),
            "v_ref": jax.ShapeDtypeStruct((4,), f32),
            "d_min": jax.ShapeDtypeStruct((n_obj + 2,), f32),
            "d_last": jax.ShapeDtypeStruct((n_obj + 2,), f32),
            "power": jax.ShapeDtypeStruct((2,), f32),
            "failed": jax.ShapeDtypeStruct((), f32),
            "ctrl": jax.ShapeDtypeStruct((w.nu,), f32),
        }
        template = self._c_args

        def run(nsim, raw, qpos, qvel, q_ref, v_ref, v_cmd, ongoing):
            h = w.handle(nsim)
            ins = [cphysics.flat_host(raw, np.uint32, nsim, 2 * w.nstate).view(np.float64),
                   cphysics.flat_host(qpos, np.float32, nsim, w.nq), cphysics.flat_host(qvel, np.float32, nsim, w.nv),
                   cphysics.flat_host(q_ref, np.float32, nsim, 4), cphysics.flat_host(v_ref, np.float32, nsim, 4),
                   cphysics.flat_host(v_cmd, np.float32, nsim, 4), cphysics.flat_host(ongoing, np.float32, nsim, n_obj + 2)]
            out = {k: np.empty((nsim, *v.shape), v.dtype) for k, v in shapes.items()}
            a = cphysics.ExcavatorArgs.from_buffer_copy(template)
            a.state_in, a.qpos32, a.qvel32, a.q_ref, a.v_ref, a.v_cmd, a.ongoing = (x.ctypes.data for x in ins)
            a.state_out = out["raw"].ctypes.data
            a.qpos_out, a.qvel_out, a.com = out["qpos"].ctypes.data, out["qvel"].ctypes.data, out["com"].ctypes.data
            a.q_ref_out, a.v_ref_out = out["q_ref"].ctypes.data, out["v_ref"].ctypes.data
            a.d_min, a.d_last, a.power = out["d_min"].ctypes.data, out["d_last"].ctypes.data, out["power"].ctypes.data
            a.failed, a.ctrl_out = out["failed"].ctypes.data, out["ctrl"].ctypes.data
            with h.lock:
                h.lib.cp_excavator_step(h.ptr, ctypes.byref(a))
            bad = out["failed"] > 0  # MuJoCo raised in the world (its outputs were not written): a NaN failure
            out["qpos"][bad], out["qvel"][bad] = np.nan, np.nan
            return out

        ongoing = jnp.concatenate([s.touching, s.ground_contact[None], s.self_contact[None]])
        r = cphysics.host_call(run, shapes, s.data.raw, s.data.qpos, s.data.qvel, s.q_ref, s.v_ref, v_cmd, ongoing)
        data = cphysics.CData(raw=r["raw"], qpos=r["qpos"], qvel=r["qvel"], subtree_com=r["com"], ctrl=r["ctrl"])
        d_min, d_last = r["d_min"], r["d_last"]
        last = (d_last[:n_obj], d_last[n_obj], d_last[n_obj + 1])
        return data, r["q_ref"], r["v_ref"], d_min[:n_obj], d_min[n_obj], d_min[n_obj + 1], r["power"], last

    # ------------------------------------------------------------------ protocol
    def reset(self, key: jax.Array) -> EnvState:
        q0 = jnp.asarray(self.start_q)
        if self.config.reset_noise > 0:
            noise = jax.random.uniform(key, (4,), minval=-self.config.reset_noise, maxval=self.config.reset_noise)
            q0 = jnp.clip(q0 + noise, self._lo, self._hi)
        data = jax.tree.map(jnp.asarray, self._data0)
        data = data.replace(qpos=data.qpos.at[self._qadr].set(q0), ctrl=q0)
        zeros_obj = jnp.zeros((self.n_objects,), jnp.float32)
        z = jnp.zeros((), jnp.float32)
        es = eng.engine_init(self.engine_params)
        inner = ExcavatorState(
            data=data,
            q_ref=q0,
            v_ref=jnp.zeros((4,), jnp.float32),
            touching=zeros_obj,
            ground_contact=z,
            self_contact=z,
            down=zeros_obj,
            totals=jnp.zeros((len(events.COUNTERS),), jnp.float32),
            self_total=z,
            engine=es,
            steps=jnp.zeros((), jnp.int32),
        )
        tip = kin.bucket_tip(q0)
        qd = jnp.zeros((4,), jnp.float32)
        info = self._info(
            inner,
            jnp.zeros((len(events.COUNTERS),), jnp.float32),
            z,
            eng.engine_outputs(self.engine_params, es),
            tip,
            self._features(data, q0, tip),
        )
        info["physics_failure"] = z
        return EnvState(inner=inner, obs=self._obs(q0, qd, tip), reward=z, terminated=z, info=info)

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        action = jnp.asarray(action, jnp.float32)
        if action.shape != (ACTION_SIZE,):
            raise ValueError(
                f"ExcavatorEnv.step: action must have shape ({ACTION_SIZE},) (swing, boom, stick, bucket), got {action.shape}"
            )
        s: ExcavatorState = state.inner
        v_cmd = jnp.clip(action, -1.0, 1.0) * self._vmax
        if self.physics == "mujoco":
            data, q_ref, v_ref, d_obj_min, d_ground_min, d_self_min, power, last = self._c_physics(s, v_cmd)
        else:
            data, q_ref, v_ref, d_obj_min, d_ground_min, d_self_min, power, last = self._mjx_physics(s, v_cmd)
        d_obj_last, d_ground_last, d_self_last = last
        cfg = self.config

        def contact_events(ongoing, d_min, d_last):
            on = d_min < 0.0
            released = d_last > cfg.touch_release
            now = jnp.where(on, 1.0, jnp.where(released, 0.0, ongoing))
            return now, jnp.maximum(now - ongoing, 0.0)

        touching, rise_obj = contact_events(s.touching, d_obj_min, d_obj_last)
        ground, rise_ground = contact_events(s.ground_contact, d_ground_min, d_ground_last)
        selfc, rise_self = contact_events(s.self_contact, d_self_min, d_self_last)

        # tip-over of poles and barrels, balls off their poles (latched)
        qpos = data.qpos
        obj_q = qpos[self._obj_qadr[:, None] + np.arange(7)]
        quat = obj_q[:, 3:7]
        cos_tilt = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
        tipped = cos_tilt < math.cos(math.radians(cfg.tip_over_deg))
        np_, nr = self.n_poles, self.n_barrels
        if self.n_balls:
            pole_idx = self._ball_pole
            top = jnp.asarray([0.0, 0.0, spec.ball_rest_height()], jnp.float32)
            rest = obj_q[pole_idx, :3] + _quat_rotate(quat[pole_idx], top)
            off = jnp.linalg.norm(obj_q[np_ + nr :, :3] - rest, axis=-1) > cfg.ball_knock_distance
            is_down = jnp.concatenate([tipped[: np_ + nr], off])
        else:
            is_down = tipped
        down = jnp.maximum(s.down, is_down.astype(jnp.float32))
        new_down = down - s.down

        inc = jnp.zeros((len(events.COUNTERS),), jnp.float32)
        ci = self._ci
        inc = inc.at[ci["poles_touched"]].set(jnp.sum(rise_obj[:np_]))
        inc = inc.at[ci["barrels_touched"]].set(jnp.sum(rise_obj[np_ : np_ + nr]))
        inc = inc.at[ci["equipment_collisions"]].set(jnp.sum(rise_obj))
        inc = inc.at[ci["poles_fell"]].set(jnp.sum(new_down[:np_]))
        inc = inc.at[ci["barrels_knocked"]].set(jnp.sum(new_down[np_ : np_ + nr]))
        inc = inc.at[ci["balls_knocked"]].set(jnp.sum(new_down[np_ + nr :]))
        inc = inc.at[ci["environment_collisions"]].set(rise_ground)

        power = power / self.n_physics
        es, engine_out = eng.engine_step(self.engine_params, s.engine, power[0], self.dt, power[1])
        inner = ExcavatorState(
            data=data,
            q_ref=q_ref,
            v_ref=v_ref,
            touching=touching,
            ground_contact=ground,
            self_contact=selfc,
            down=down,
            totals=s.totals + inc,
            self_total=s.self_total + rise_self,
            engine=es,
            steps=s.steps + 1,
        )
        q, qd = self._arm(data)
        tip = kin.bucket_tip(q)
        info = self._info(inner, inc, rise_self, engine_out, tip, self._features(data, q, tip))
        dist = info["bucket_goal_distance"]
        obs, reward = self._obs(q, qd, tip), self._reward(dist)
        # Safety net: should the physics ever diverge (see spec.ARMATURE), the episode ends here with zero
        # obs and reward, the previous step's info (so distances, averages and scores keep their last
        # finite values instead of NaN or a misleading 0) and ``physics_failure = 1``.
        ok = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        at_goal = ((dist < cfg.goal_tolerance) & cfg.goal_terminates).astype(jnp.float32)
        prev = state.info or {}
        info = {k: jnp.where(ok, v, prev[k] if k in prev else jnp.zeros_like(v)) for k, v in info.items()}
        info["physics_failure"] = (~ok).astype(jnp.float32)
        return EnvState(
            inner=inner,
            obs=jnp.where(ok, obs, 0.0),
            reward=jnp.where(ok, reward + cfg.goal_bonus * at_goal, 0.0),
            terminated=jnp.where(ok, at_goal, 1.0),
            info=info,
        )


def info_keys() -> tuple[str, ...]:
    """The fixed keys of ``EnvState.info`` (for dataset columns and reward hooks)."""
    keys = []
    for c in (*events.COUNTERS, *EXTRA_COUNTERS):
        keys += [c, f"total_{c}"]
    keys.append("score")
    keys += list(eng.ENGINE_KEYS)
    keys += [*TRACK_KEYS, "bucket_angle_deg", "bucket_height_m"]
    keys += ["bucket_goal_distance", "start_goal_distance", "task_reward", "success", "physics_failure"]
    return tuple(keys)


def _brax_base():
    return quiet_import("brax.envs.base")


class BraxExcavatorEnv(_brax_base().Env):
    """The excavator as a ``brax.envs.base.Env`` (so Brax wrappers and trainers can drive it).

    ``State.pipeline_state`` holds :class:`ExcavatorState`, ``State.metrics`` the env's per-step
    info (all floats, so Brax's ``EpisodeWrapper`` can sum them) and ``State.info`` is left to Brax's
    wrappers.  Episode time limits come from Brax's own wrappers (``envs.training.wrap`` with
    ``episode_length=EPISODE_LENGTH``).
    """

    def __init__(self, config: Optional[ExcavatorConfig] = None, *, env: Optional[ExcavatorEnv] = None, **kwargs):
        if env is not None and (config is not None or kwargs):
            raise ValueError("BraxExcavatorEnv: give either an ExcavatorEnv (env=) or its settings, not both")
        self.env = env if env is not None else ExcavatorEnv(config, **kwargs)

    def reset(self, rng: jax.Array):
        s = self.env.reset(rng)
        brax_base = _brax_base()
        return brax_base.State(
            pipeline_state=s.inner, obs=s.obs, reward=s.reward, done=s.terminated, metrics=dict(s.info), info={}
        )

    def step(self, state, action: jax.Array):
        es = EnvState(inner=state.pipeline_state, obs=state.obs, reward=state.reward, terminated=state.done, info={})
        s = self.env.step(es, action)
        # merge, not replace: Brax's wrappers add their own metrics (EvalWrapper: 'reward') at reset, and a scan
        # over steps needs the same metrics keys coming out as going in
        return state.replace(pipeline_state=s.inner, obs=s.obs, reward=s.reward, done=s.terminated,
                             metrics={**state.metrics, **s.info})

    @property
    def observation_size(self) -> int:
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.env.dt
