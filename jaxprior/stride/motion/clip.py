"""The kinematic reference clip of STRIDE (thesis ch. 4): :class:`MotionClip` on the Brax humanoid, built from
poses with finite-difference velocities (:func:`make_clip`), resampled (:func:`resample_clip`) or moved on the
ground (:func:`transform_clip`). The procedural clips (:mod:`jaxprior.stride.motion.motions`) and retargeted mocap
(:mod:`jaxprior.stride.motion.retarget`) are both of this type.
"""

from __future__ import annotations

import math
import numbers

import jax
import numpy as np
from flax import struct

from jaxprior.envs import humanoid
from jaxprior.envs import rotations as rot


@struct.dataclass
class MotionClip:
    """A kinematic reference clip on the Brax humanoid (a pytree; ``fps`` and ``name`` are static).

    Attributes (``T`` frames):
      root_pos: ``(T, 3)`` torso position, world frame, metres.
      root_quat: ``(T, 4)`` torso orientation, wxyz (MuJoCo's order).
      joint_pos: ``(T, 17)`` hinge angles in :data:`jaxprior.envs.humanoid.JOINT_NAMES` order, radians.
      root_lin_vel: ``(T, 3)`` finite-difference root velocity, world frame.
      root_ang_vel: ``(T, 3)`` finite-difference root angular velocity, *world* frame
        (:meth:`qvel` converts it to MuJoCo's body-frame convention).
      joint_vel: ``(T, 17)`` finite-difference joint velocities.
      fps: frames per second.
      name: behaviour or source name.

    :func:`make_clip` stores float32 NumPy arrays (clips are built offline); as pytree leaves they
    become JAX arrays wherever they enter ``jit``.
    """

    root_pos: jax.Array
    root_quat: jax.Array
    joint_pos: jax.Array
    root_lin_vel: jax.Array
    root_ang_vel: jax.Array
    joint_vel: jax.Array
    fps: float = struct.field(pytree_node=False)
    name: str = struct.field(pytree_node=False, default="clip")

    @property
    def num_frames(self) -> int:
        return int(self.root_pos.shape[0])

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def qpos(self) -> jax.Array:
        """``(T, 24)`` MuJoCo positions."""
        return humanoid.pose_to_qpos(self.root_pos, self.root_quat, self.joint_pos)

    def qvel(self) -> jax.Array:
        """``(T, 23)`` MuJoCo velocities (root angular velocity in the root body frame)."""
        return humanoid.velocities_to_qvel(self.root_quat, self.root_lin_vel, self.root_ang_vel, self.joint_vel)


def make_clip(root_pos, root_quat, joint_pos, fps: float, name: str = "clip") -> MotionClip:
    """Build a :class:`MotionClip` from poses, with finite-difference velocities.

    Raises ``ValueError`` naming the offending field if a shape is wrong or a value is not finite.
    """
    if not (isinstance(fps, numbers.Real) and fps > 0 and math.isfinite(fps)):
        raise ValueError(f"make_clip({name}): fps must be a positive number, got {fps!r}")
    root_pos = np.asarray(root_pos, np.float32)
    root_quat = np.asarray(root_quat, np.float32)
    joint_pos = np.asarray(joint_pos, np.float32)
    t = root_pos.shape[0] if root_pos.ndim else 0
    for label, arr, width in (
        ("root_pos", root_pos, 3),
        ("root_quat", root_quat, 4),
        ("joint_pos", joint_pos, humanoid.NUM_JOINTS),
    ):
        if arr.ndim != 2 or arr.shape != (t, width):
            raise ValueError(f"make_clip({name}): {label} must have shape (T={t}, {width}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"make_clip({name}): {label} has non-finite values")
    if t < 2:
        raise ValueError(f"make_clip({name}): a clip needs at least 2 frames, got {t}")
    root_quat = np.array(rot.quat_normalize(root_quat), np.float32)
    # Keep the quaternion track on one hemisphere so that interpolation and differences are continuous.
    flips = np.cumprod(np.where(np.sum(root_quat[1:] * root_quat[:-1], axis=-1) < 0, -1.0, 1.0))
    root_quat[1:] *= flips[:, None].astype(np.float32)
    dt = 1.0 / float(fps)
    return MotionClip(
        root_pos=root_pos,
        root_quat=root_quat,
        joint_pos=joint_pos,
        root_lin_vel=rot.finite_difference(root_pos, dt),
        root_ang_vel=rot.angular_velocity(root_quat, dt),
        joint_vel=rot.finite_difference(joint_pos, dt),
        fps=float(fps),
        name=name,
    )


def resample_clip(clip: MotionClip, fps: float) -> MotionClip:
    """Resample ``clip`` to ``fps`` over the same time span (linear for positions and angles, slerp for
    the root orientation), then recompute the velocities.  Use it to match the env's control rate
    (:data:`jaxprior.envs.humanoid.CONTROL_FPS`) before building AMP transitions."""
    if fps <= 0:
        raise ValueError(f"resample_clip({clip.name}): fps must be positive, got {fps}")
    n = max(2, int(math.floor(clip.duration * fps + 1e-6)) + 1)
    src = np.arange(n) / fps * clip.fps  # fractional source frame of each new frame
    i0 = np.clip(np.floor(src).astype(int), 0, clip.num_frames - 2)
    w = np.clip(src - i0, 0.0, 1.0).astype(np.float32)

    def lerp(a):
        a = np.asarray(a)
        return a[i0] * (1 - w[:, None]) + a[i0 + 1] * w[:, None]

    quat = rot.quat_slerp(np.asarray(clip.root_quat)[i0], np.asarray(clip.root_quat)[i0 + 1], w)
    return make_clip(lerp(clip.root_pos), quat, lerp(clip.joint_pos), fps, clip.name)


def transform_clip(clip: MotionClip, yaw: float = 0.0, offset=(0.0, 0.0)) -> MotionClip:
    """Rotate a clip about the world ``z`` axis by ``yaw`` (through the origin) and shift it on the ground."""
    q = rot.quat_from_yaw(np.asarray(yaw, np.float64))
    pos = rot.quat_rotate(q, np.asarray(clip.root_pos, np.float64)) + np.asarray([offset[0], offset[1], 0.0])
    quat = rot.quat_mul(q, np.asarray(clip.root_quat, np.float64))
    return make_clip(pos, quat, clip.joint_pos, clip.fps, clip.name)
