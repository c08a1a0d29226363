"""Goal-conditioned humanoid tasks for STRIDE and AMP (thesis ch. 4, §4.5; Peng et al. 2021, App. A).

:class:`HumanoidTaskEnv` implements jaxprior's :class:`~jaxprior.core.env.Env` protocol on Brax's open
``humanoid`` with the MJX backend (13 bodies, 17 actuated hinges; see :mod:`jaxprior.envs.humanoid`).
The physics, the 244-d proprioceptive frame (Brax's ``_get_obs``: ``qpos[2:]``, ``qvel``, centre-of-mass
inertia and velocity, actuator forces) and the action scaling are Brax's; the goal, the reward, the fall
termination, the reset distribution and the observation window are ours.

Observation layout (what :class:`jaxprior.stride.policy.StridePolicy` expects, Alg. 4.1 inputs)::

    obs = [X_{t-n}, X_{t-n+1}, ..., X_t, g_t]          oldest frame first
    size = window_frames * 244 + goal_size            (window_frames = n + 1, Eq. 4.4)

so ``StrideConfig(frame_size=244, goal_size=env.goal_size, action_size=17,
window_frames=config.window_frames)`` matches (:meth:`HumanoidTaskEnv.stride_sizes` returns exactly these).
The window lives in the env state; after a reset it holds the reset frame ``window_frames`` times.

Goals ``g_t`` are written in the character's *heading frame* (world frame turned by the torso's yaw,
as :mod:`jaxprior.stride.motion.amp_obs` uses), so the same goal reads the same wherever the character stands
and whichever way it faces.  Per task (``goal_size`` in brackets):

=================  ===  ===============================================================================
``heading``          3  ``[cos Δ, sin Δ, v*]``: target direction d* relative to the heading, target speed
``location``         2  ``[x, y]``: target position relative to the torso, heading frame
``heading_aim``      5  ``heading`` + ``[cos Δ_f, sin Δ_f]``: facing direction f* relative to the heading
``location_aim``     4  ``location`` + ``[cos Δ_f, sin Δ_f]``
=================  ===  ===============================================================================

Rewards (AMP's task rewards, Peng et al. 2021, App. A; ``v`` = horizontal centre-of-mass velocity):

* heading: ``r = exp(-k_v (v* - d*·v)²)`` (``k_v`` = :attr:`TaskEnvConfig.velocity_scale`, AMP 0.25);
* location: ``r = w_p exp(-k_p ||x* - x_root||²) + (1 - w_p) exp(-k_v max(0, v* - d̂·v)²)`` with ``d̂``
  the unit vector to the target and the velocity term ``1`` inside ``reach_radius`` (AMP: w_p = 0.7,
  k_p = 0.5);
* aim variants: ``r = (1 - w_f) r_move + w_f max(0, f*·f)`` with ``f`` the torso heading direction.

A fall (torso height below :attr:`TaskEnvConfig.fall_height`, or non-finite physics) terminates the
episode with reward ``termination_reward`` instead (r_min = -1, Table 4.1).  Goals are drawn at every
reset and, with ``resample_every > 0``, again every that many steps of the episode (location targets
are then placed around the character's current position).

Reset: with probability ``reference_init_prob`` from a random frame of a reference clip ("reference
state initialisation", Peng et al. 2018/2021), moved to the origin and turned to a random yaw, else
Brax's default (standing at 1.4 m, ±0.01 uniform noise on ``qpos``/``qvel``).

AMP features: every state carries the discriminator window ``info["amp_obs"]`` (``amp_frames * 62``,
oldest first, the layout of :func:`jaxprior.stride.motion.amp_obs.amp_observation`) ending at the newest state,
and ``info["amp_features"]`` (62) of that state, so the AMP hook reads them from ``StepData.info`` of
the pre-reset transition with no recomputation.  After a reference-state reset the older frames of the
window are the clip's preceding frames; after a default reset they repeat the reset frame.

Deviations and choices (none of these numbers is given in the thesis, whose character is a 28-DoF
IsaacGym humanoid with tasks described only in its supplement):

* **AMP features from the tree walk by default.**  ``amp_feature_source='tree'`` computes the features
  with :func:`jaxprior.stride.motion.amp_obs.amp_features` (forward kinematics of the new ``qpos``), exactly as
  the reference clips are featurised.  ``'data'`` reads MJX's ``geom_xpos`` with
  :func:`~jaxprior.stride.motion.amp_obs.amp_features_from_data` (no extra kinematics), but after ``mjx.step``
  those positions belong to the state before the last physics sub-step (see ``amp_obs``), so
  simulated and reference windows would differ slightly.
* **Centre-of-mass velocity** is the finite difference of MJX's ``subtree_com`` of the torso over the
  control step (Brax's own forward reward does the same; both ends lag by one sub-step alike).
* **Aim = facing.**  "Aim" in Composite Motion (Xu et al. 2023a) points the character's arm at a
  target; with the Brax humanoid's 2-DoF shoulders we use a torso-facing target instead (the facing
  reward of ASE/AMP-style heading tasks).
* Target speeds ``speed_range`` default to 0.5-2.0 m/s, the span of the procedural gait library
  (:mod:`jaxprior.stride.motion.motions`: 0.5 m/s limp to 2.1 m/s run).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Literal, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core import config as cfglib
from jaxprior.core.config import field
from jaxprior.envs import cphysics
from jaxprior.envs import humanoid
from jaxprior.core.env import EnvState
from jaxprior.stride.motion import amp_obs
from jaxprior.stride.motion.clip import MotionClip, resample_clip
from jaxprior.stride.motion.gaits import BEHAVIOURS
from jaxprior.stride.motion import motions
from jaxprior.envs import rotations as rot
from jaxprior.envs.quiet_imports import quiet_import

TASKS = ("heading", "location", "heading_aim", "location_aim")
#: Goal sizes per task (see the module docstring for the layout).
GOAL_SIZES = {"heading": 3, "location": 2, "heading_aim": 5, "location_aim": 4}
#: Size of one proprioceptive frame X_t: Brax humanoid's observation.
FRAME_SIZE = 244


@dataclasses.dataclass(frozen=True)
class TaskEnvConfig:
    """Options of :class:`HumanoidTaskEnv` (defaults: the settings we train with; Table 4.1 values: :func:`experiments.stride.paper_task_env_config`)."""

    task: Literal["heading", "location", "heading_aim", "location_aim"] = field(
        "heading", doc="Goal type g_t (module docstring): target heading+speed, target location, or either plus facing."
    )
    window_frames: int = field(
        4, doc="n + 1: proprioceptive frames X_{t-n..t} in the observation (Eq. 4.4; = StrideConfig.window_frames).", low=1
    )
    amp_frames: int = field(2, doc="Frames per AMP discriminator window in info['amp_obs'] (AMP: 2 = one transition).", low=2)
    speed_range: tuple[float, float] = field((0.5, 2.0), doc="Target speed v* drawn uniformly from [lo, hi], m/s.", low=0.0)
    distance_range: tuple[float, float] = field(
        (1.0, 5.0), doc="Location tasks: target drawn at this distance range from the torso, m.", low=0.0
    )
    resample_every: int = field(0, doc="Draw a new goal every this many steps within an episode (0: only at reset).", low=0)
    velocity_scale: float = field(0.25, doc="k_v in exp(-k_v (v* - d·v)^2) (AMP App. A).", low=0.0)
    position_scale: float = field(0.5, doc="k_p in exp(-k_p ||x* - x||^2) of the location reward (AMP App. A).", low=0.0)
    position_weight: float = field(0.7, doc="w_p: weight of the position term of the location reward (AMP App. A).", low=0.0, high=1.0)
    reach_radius: float = field(0.5, doc="Location tasks: within this distance the velocity term is 1, m.", low=0.0)
    facing_weight: float = field(0.3, doc="w_f: weight of the facing term in the aim variants.", low=0.0, high=1.0)
    fall_height: float = field(0.8, doc="Terminate when the torso is lower than this, m (Brax's own limit is 1.0).", low=0.0)
    termination_reward: float = field(0.0, doc="Reward of the terminal (fallen) step (Table 4.1: r_min = -1).")
    reference_init_prob: float = field(
        0.0, doc="Probability of resetting from a random reference-clip frame (needs clips).", low=0.0, high=1.0
    )
    reset_noise: float = field(0.01, doc="Uniform noise on qpos/qvel of a default reset (Brax's reset_noise_scale).", low=0.0)
    amp_feature_source: Literal["tree", "data"] = field(
        "tree", doc="AMP features from tree forward kinematics of the new qpos (exact) or from MJX geom_xpos (lagged)."
    )
    physics: str = field(
        "auto", doc="Physics engine: mujoco = MuJoCo's C engine on the host CPU (Brax's model and solver settings, all "
        "worlds of a step in one call), mjx = Brax's MJX pipeline (what the figures before 2026-12-25 used), auto = "
        "mujoco when JAX's default backend is the CPU, else mjx (jaxprior/envs/cphysics.py).",
        choices=("auto", "mjx", "mujoco"),
    )

    def __post_init__(self):
        cfglib.validate(self)
        for name in ("speed_range", "distance_range"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise cfglib.ConfigError(f"TaskEnvConfig.{name}: expected (lo, hi) with lo <= hi, got {(lo, hi)}")

    @property
    def goal_size(self) -> int:
        return GOAL_SIZES[self.task]



@struct.dataclass
class TaskState:
    """The inner state of one world of :class:`HumanoidTaskEnv`."""

    pipeline: Any  # Brax MJX pipeline state (an mjx.Data)
    window: jax.Array  # (window_frames, 244) proprioceptive frames, oldest first
    amp_window: jax.Array  # (amp_frames, 62) AMP features, oldest first
    target_dir: jax.Array  # (2,) unit world-frame heading target d*
    target_speed: jax.Array  # () v*
    target_pos: jax.Array  # (2,) world-frame location target x*
    face_dir: jax.Array  # (2,) unit world-frame facing target f*
    steps: jax.Array  # () int32 steps since reset
    key: jax.Array  # the world's own key stream (goal resampling)


@struct.dataclass
class CPipeline:
    """The humanoid's physics state under ``physics=mujoco``: what Brax's MJX pipeline state offers the env.

    ``q``, ``qd``, ``x`` and ``xd`` are built from MuJoCo's fields as ``brax.mjx.pipeline`` builds them (so
    Brax's own ``_get_obs`` reads them); like an ``mjx.Data`` after ``mjx.step``, the derived fields
    (``xpos``, ``xquat``, ``cvel``, ``subtree_com``, ``geom_xpos``) belong to the state before the last substep.
    """

    data: cphysics.CData
    xpos: jax.Array
    xquat: jax.Array
    cvel: jax.Array
    geom_xpos: jax.Array
    body_rootid: tuple = struct.field(pytree_node=False, default=())

    @property
    def qpos(self):
        return self.data.qpos

    @property
    def qvel(self):
        return self.data.qvel

    @property
    def q(self):
        return self.data.qpos

    @property
    def qd(self):
        return self.data.qvel

    @property
    def subtree_com(self):
        return self.data.subtree_com

    @property
    def x(self):
        base = quiet_import("brax.base")
        return base.Transform(pos=self.xpos[1:], rot=self.xquat[1:])

    @property
    def xd(self):
        base = quiet_import("brax.base")
        cvel = base.Motion(vel=self.cvel[1:, 3:], ang=self.cvel[1:, :3])
        offset = self.xpos[1:, :] - self.data.subtree_com[np.asarray(self.body_rootid[1:])]
        return base.Transform.create(pos=offset).vmap().do(cvel)


@struct.dataclass
class ReferenceFrames:
    """Reference frames for reference-state initialisation (a pytree of constants).

    ``qpos (N, 24)``, ``qvel (N, 23)`` and ``features (N, 62)`` are all clips' frames, clip after clip;
    ``starts (M,)`` lists the frames that have ``amp_frames - 1`` predecessors in the same clip.
    """

    qpos: jax.Array
    qvel: jax.Array
    features: jax.Array
    starts: jax.Array


def reference_frames(
    clips: Mapping[str, MotionClip] | Sequence[MotionClip], amp_frames: int, *, fps: float = humanoid.CONTROL_FPS
) -> ReferenceFrames:
    """Preprocess clips (resampled to ``fps``, default the env's control rate) for reference-state init."""
    items = list(clips.values()) if isinstance(clips, Mapping) else list(clips)
    if not items:
        raise ValueError("reference_frames: no clips given")
    qpos, qvel, feats, starts = [], [], [], []
    total = 0
    for clip in items:
        if not isinstance(clip, MotionClip):
            raise TypeError(f"reference_frames: expected MotionClip items, got {type(clip).__name__}")
        clip = resample_clip(clip, fps)
        if clip.num_frames < amp_frames:
            raise ValueError(
                f"reference_frames: clip {clip.name!r} has {clip.num_frames} frames, fewer than amp_frames={amp_frames}"
            )
        qpos.append(np.asarray(clip.qpos(), np.float32))
        qvel.append(np.asarray(clip.qvel(), np.float32))
        feats.append(amp_obs.clip_features(clip))
        starts.append(np.arange(total + amp_frames - 1, total + clip.num_frames, dtype=np.int32))
        total += clip.num_frames
    return ReferenceFrames(
        qpos=jnp.asarray(np.concatenate(qpos)),
        qvel=jnp.asarray(np.concatenate(qvel)),
        features=jnp.asarray(np.concatenate(feats)),
        starts=jnp.asarray(np.concatenate(starts)),
    )


def _unit(angle):
    return jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)


def _to_heading(heading, v):
    """Rotate world-frame 2-vectors ``v`` by ``-heading``."""
    c, s = jnp.cos(heading), jnp.sin(heading)
    return jnp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


class HumanoidTaskEnv:
    """Goal-conditioned Brax MJX humanoid (see the module docstring for obs, goals, rewards, resets).

    Args:
      config: a :class:`TaskEnvConfig`.
      clips: reference clips for reference-state init (required when ``config.reference_init_prob > 0``),
        a sequence or a name → clip mapping such as :func:`jaxprior.stride.motion.motions.library`.
    """

    discrete = False

    def __init__(self, config: TaskEnvConfig = TaskEnvConfig(), clips=None):
        if not isinstance(config, TaskEnvConfig):
            raise TypeError(f"HumanoidTaskEnv: config must be a TaskEnvConfig, got {type(config).__name__}")
        if config.reference_init_prob > 0 and not clips:
            raise ValueError(
                f"HumanoidTaskEnv: reference_init_prob={config.reference_init_prob} needs reference clips, got none"
            )
        brax_envs = quiet_import("brax.envs")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.brax_env = brax_envs.get_environment("humanoid", backend="mjx")
        # Brax's ``observation_size`` property runs an eager (op-by-op) reset, minutes on a busy CPU; the
        # 244-d frame is instead checked when tracing (the window is built with shape (n + 1, 244)).
        if int(self.brax_env.action_size) != humanoid.NUM_JOINTS:
            raise ValueError(
                f"HumanoidTaskEnv: expected the Brax humanoid's {humanoid.NUM_JOINTS} actuators, got {self.brax_env.action_size}"
            )
        self.config = config
        self.reference = reference_frames(clips, config.amp_frames) if clips else None
        self.frame_size = FRAME_SIZE
        self.goal_size = config.goal_size
        self.action_size = int(self.brax_env.action_size)
        self.observation_size = config.window_frames * FRAME_SIZE + self.goal_size
        self.amp_observation_size = config.amp_frames * amp_obs.AMP_FEATURE_SIZE
        self.dt = float(self.brax_env.dt)
        sys = self.brax_env.sys
        self._ctrl_lo = np.asarray(sys.actuator.ctrl_range[:, 0], np.float32)
        self._ctrl_hi = np.asarray(sys.actuator.ctrl_range[:, 1], np.float32)
        self._init_q = np.asarray(sys.init_q, np.float32)
        self.physics = cphysics.resolve(config.physics, "HumanoidTaskEnv")
        if self.physics == "mujoco":
            import mujoco

            m = copy.deepcopy(sys.mj_model)  # Brax's model, with the solver settings of its MJX humanoid (brax/envs/humanoid.py)
            for name in ("timestep", "solver", "iterations", "ls_iterations", "disableflags"):
                setattr(m.opt, name, np.asarray(getattr(sys.opt, name)).item())
            self.worlds = cphysics.Worlds(m)
            self._n_frames = int(self.brax_env._n_frames)
            d = mujoco.MjData(m)
            d.qpos[:] = self._init_q
            mujoco.mj_forward(m, d)
            self._data0 = self.worlds.data(d)
            self._rootid = tuple(int(i) for i in m.body_rootid)

    def stride_sizes(self) -> dict:
        """Keyword arguments for :class:`jaxprior.stride.policy.StrideConfig` that match this env's obs."""
        return dict(
            frame_size=FRAME_SIZE,
            goal_size=self.goal_size,
            action_size=self.action_size,
            window_frames=self.config.window_frames,
        )

    # ------------------------------------------------------------------ physics
    _C_FIELDS = ("xpos", "xquat", "cvel", "geom_xpos")

    def _c_pipeline(self, data, fields):
        return CPipeline(data=data, body_rootid=self._rootid, **{f: fields[f] for f in self._C_FIELDS})

    def _pipeline_init(self, qpos, qvel):
        if self.physics == "mjx":
            return self.brax_env.pipeline_init(qpos, qvel)
        d0 = jax.tree.map(jnp.asarray, self._data0)
        d0 = d0.replace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))
        data, fields, _ = cphysics.frames_step(self.worlds, d0, jnp.zeros((self.worlds.nu,), jnp.float32), 0,
                                               self._C_FIELDS)
        return self._c_pipeline(data, fields)

    def _pipeline_step(self, ps, ctrl):
        if self.physics == "mjx":
            return self.brax_env.pipeline_step(ps, ctrl)
        data, fields, _ = cphysics.frames_step(self.worlds, ps.data, ctrl, self._n_frames, self._C_FIELDS)
        return self._c_pipeline(data, fields)

    # ------------------------------------------------------------------ pieces
    def _features(self, ps) -> jax.Array:
        if self.config.amp_feature_source == "data":
            f = amp_obs.amp_features_from_data(ps)
        else:
            f = amp_obs.amp_features(ps.qpos, ps.qvel)
        return jnp.nan_to_num(f.astype(jnp.float32))

    def _frame(self, ps, action) -> jax.Array:
        frame = self.brax_env._get_obs(ps, action)
        if frame.shape != (FRAME_SIZE,):
            raise ValueError(f"HumanoidTaskEnv: expected Brax humanoid frames of shape ({FRAME_SIZE},), got {frame.shape}")
        return jnp.nan_to_num(frame.astype(jnp.float32))

    def _sample_goal(self, key, root_xy):
        c = self.config
        k_dir, k_speed, k_dist, k_face = jax.random.split(key, 4)
        ang = jax.random.uniform(k_dir, (), minval=-math.pi, maxval=math.pi)
        speed = jax.random.uniform(k_speed, (), minval=c.speed_range[0], maxval=c.speed_range[1])
        dist = jax.random.uniform(k_dist, (), minval=c.distance_range[0], maxval=c.distance_range[1])
        face = jax.random.uniform(k_face, (), minval=-math.pi, maxval=math.pi)
        d = _unit(ang)
        return d, speed, root_xy + dist * d, _unit(face)

    def _goal_obs(self, ts: TaskState, ps) -> jax.Array:
        heading = rot.heading_angle(ps.qpos[3:7])
        parts = []
        if self.config.task.startswith("heading"):
            parts += [_to_heading(heading, ts.target_dir), ts.target_speed[None]]
        else:
            parts.append(_to_heading(heading, ts.target_pos - ps.qpos[:2]))
        if self.config.task.endswith("_aim"):
            parts.append(_to_heading(heading, ts.face_dir))
        return jnp.concatenate(parts).astype(jnp.float32)

    def _obs(self, ts: TaskState) -> jax.Array:
        return jnp.concatenate([ts.window.reshape(-1), self._goal_obs(ts, ts.pipeline)])

    def _info(self, ts: TaskState, task_reward, com_vel) -> dict:
        ps = ts.pipeline
        heading = rot.heading_angle(ps.qpos[3:7])
        return {
            "amp_obs": ts.amp_window.reshape(-1),
            "amp_features": ts.amp_window[-1],
            "task_reward": jnp.asarray(task_reward, jnp.float32),
            "root_height": ps.qpos[2].astype(jnp.float32),
            "heading_speed": jnp.dot(ts.target_dir, com_vel).astype(jnp.float32),
            "goal_distance": jnp.linalg.norm(ts.target_pos - ps.qpos[:2]).astype(jnp.float32),
            "facing_cos": jnp.dot(ts.face_dir, _unit(heading)).astype(jnp.float32),
        }

    # ------------------------------------------------------------------ reset
    def _initial_pose(self, key):
        c = self.config
        k_noise_q, k_noise_v, k_ref, k_pick, k_yaw = jax.random.split(key, 5)
        n = c.reset_noise
        qpos = jnp.asarray(self._init_q) + jax.random.uniform(k_noise_q, (humanoid.QPOS_SIZE,), minval=-n, maxval=n)
        qvel = jax.random.uniform(k_noise_v, (humanoid.QVEL_SIZE,), minval=-n, maxval=n)
        history = None
        if self.reference is not None and c.reference_init_prob > 0:
            ref = self.reference
            idx = ref.starts[jax.random.randint(k_pick, (), 0, ref.starts.shape[0])]
            yaw = jax.random.uniform(k_yaw, (), minval=-math.pi, maxval=math.pi)
            turn = rot.quat_from_yaw(yaw)
            rq = ref.qpos[idx]
            r_quat = rot.quat_mul(turn, rq[3:7])
            r_pos = jnp.concatenate([jnp.zeros((2,)), rq[2:3]])
            r_qpos = jnp.concatenate([r_pos, r_quat, rq[7:]])
            rv = ref.qvel[idx]
            # Linear velocity is world-frame (turns with the yaw); angular velocity is body-frame (does not).
            r_qvel = jnp.concatenate([rot.quat_rotate(turn, rv[:3]), rv[3:]])
            use_ref = jax.random.uniform(k_ref) < c.reference_init_prob
            qpos = jnp.where(use_ref, r_qpos, qpos)
            qvel = jnp.where(use_ref, r_qvel, qvel)
            offsets = jnp.arange(c.amp_frames - 1, 0, -1)
            history = (use_ref, ref.features[idx - offsets])  # (amp_frames - 1, 62), yaw/xy invariant
        return qpos, qvel, history

    def reset(self, key: jax.Array) -> EnvState:
        c = self.config
        k_pose, k_goal, k_stream = jax.random.split(key, 3)
        qpos, qvel, history = self._initial_pose(k_pose)
        ps = self._pipeline_init(qpos, qvel)
        zeros_a = jnp.zeros((self.action_size,), jnp.float32)
        frame = self._frame(ps, zeros_a)
        feat = self._features(ps)
        older = jnp.broadcast_to(feat, (c.amp_frames - 1, feat.shape[0]))
        if history is not None:
            older = jnp.where(history[0], history[1], older)
        d, speed, pos, face = self._sample_goal(k_goal, qpos[:2])
        ts = TaskState(
            pipeline=ps,
            window=jnp.broadcast_to(frame, (c.window_frames, FRAME_SIZE)),
            amp_window=jnp.concatenate([older, feat[None]], axis=0),
            target_dir=d,
            target_speed=speed,
            target_pos=pos,
            face_dir=face,
            steps=jnp.zeros((), jnp.int32),
            key=k_stream,
        )
        return EnvState(
            inner=ts,
            obs=self._obs(ts),
            reward=jnp.zeros((), jnp.float32),
            terminated=jnp.zeros((), jnp.float32),
            info=self._info(ts, 0.0, jnp.zeros((2,), jnp.float32)),
        )

    # ------------------------------------------------------------------ step
    def _task_reward(self, ts: TaskState, ps, com_vel) -> jax.Array:
        c = self.config
        if c.task.startswith("heading"):
            err = ts.target_speed - jnp.dot(ts.target_dir, com_vel)
            r = jnp.exp(-c.velocity_scale * err**2)
        else:
            delta = ts.target_pos - ps.qpos[:2]
            dist = jnp.linalg.norm(delta)
            r_pos = jnp.exp(-c.position_scale * dist**2)
            toward = delta / jnp.maximum(dist, 1e-6)
            err = jnp.maximum(0.0, ts.target_speed - jnp.dot(toward, com_vel))
            r_vel = jnp.where(dist < c.reach_radius, 1.0, jnp.exp(-c.velocity_scale * err**2))
            r = c.position_weight * r_pos + (1.0 - c.position_weight) * r_vel
        if c.task.endswith("_aim"):
            facing = _unit(rot.heading_angle(ps.qpos[3:7]))
            r = (1.0 - c.facing_weight) * r + c.facing_weight * jnp.maximum(0.0, jnp.dot(ts.face_dir, facing))
        return r

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        c = self.config
        ts: TaskState = state.inner
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        ctrl = (a + 1.0) * (self._ctrl_hi - self._ctrl_lo) * 0.5 + self._ctrl_lo
        ps0 = ts.pipeline
        ps = self._pipeline_step(ps0, ctrl)
        com_vel = (ps.subtree_com[1, :2] - ps0.subtree_com[1, :2]) / self.dt
        com_vel = jnp.nan_to_num(com_vel.astype(jnp.float32))

        steps = ts.steps + 1
        key, k_goal = jax.random.split(ts.key)
        d, speed, pos, face = ts.target_dir, ts.target_speed, ts.target_pos, ts.face_dir
        if c.resample_every > 0:
            nd, ns, npos, nf = self._sample_goal(k_goal, ps.qpos[:2])
            new = (steps % c.resample_every) == 0
            d, speed, pos, face = (jnp.where(new, x, y) for x, y in ((nd, d), (ns, speed), (npos, pos), (nf, face)))
        feat = self._features(ps)
        ts = TaskState(
            pipeline=ps,
            window=jnp.concatenate([ts.window[1:], self._frame(ps, ctrl)[None]], axis=0),
            amp_window=jnp.concatenate([ts.amp_window[1:], feat[None]], axis=0),
            target_dir=d,
            target_speed=speed,
            target_pos=pos,
            face_dir=face,
            steps=steps,
            key=key,
        )
        # The reward scores the goal that was active during the step (before any resampling).
        r_task = self._task_reward(state.inner.replace(pipeline=ps), ps, com_vel)
        finite = jnp.all(jnp.isfinite(ps.qpos)) & jnp.all(jnp.isfinite(ps.qvel))
        fell = (ps.qpos[2] < c.fall_height) | ~finite
        reward = jnp.where(fell, c.termination_reward, r_task).astype(jnp.float32)
        return EnvState(
            inner=ts,
            obs=self._obs(ts),
            reward=reward,
            terminated=fell.astype(jnp.float32),
            info=self._info(ts, r_task, com_vel),
        )


def make_task_env(config: Optional[TaskEnvConfig] = None, *, clip_seconds: float = 2.0, behaviours=None) -> HumanoidTaskEnv:
    """A :class:`HumanoidTaskEnv` whose reference-state init (if enabled) uses procedural clips of
    ``behaviours`` (default: all of :data:`jaxprior.stride.motion.gaits.BEHAVIOURS`) at the control rate."""
    config = config or TaskEnvConfig()
    clips = None
    if config.reference_init_prob > 0:
        names = behaviours or BEHAVIOURS
        clips = [motions.generate(b, clip_seconds, humanoid.CONTROL_FPS) for b in names]
    return HumanoidTaskEnv(config, clips)
