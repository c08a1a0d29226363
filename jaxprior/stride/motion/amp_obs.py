"""AMP observations: the per-frame features a style discriminator sees (Peng et al. 2021; thesis §4.3.1).

STRIDE rewards style with an adversarial discriminator "following Xu et al. (2023a)" (thesis §4.4.1.3),
i.e. AMP's: the discriminator scores short windows of consecutive character states, real ones drawn
from reference clips and fake ones from the policy.  The same feature function must be applied to both,
so it is defined here once, on MuJoCo ``(qpos, qvel)``, and used for reference clips and simulated
humanoid states alike.

Per frame (``AMP_FEATURE_SIZE = 62``; layout in :data:`AMP_FEATURE_SLICES`):

=================  ====  =========================================================================
root_height          1   torso height above the ground (world ``z``)
root_rotation        6   torso orientation with the heading removed, as tangent/normal vectors
                         (the torso's ``+x`` and ``+z`` axes in its heading frame)
root_lin_vel         3   torso linear velocity in the heading frame
root_ang_vel         3   torso angular velocity in the heading frame
joint_pos           17   hinge angles (``qpos[7:]``)
joint_vel           17   hinge velocities (``qvel[6:]``)
key_pos             15   hands, feet and head (:data:`~jaxprior.envs.humanoid.END_EFFECTORS`) relative
                         to the torso, in the heading frame
=================  ====  =========================================================================

The *heading frame* is the world frame turned by the torso's yaw, so every feature is invariant to
where the character is on the ground and which way it faces (Peng et al. 2021, §6).  Deviation from
AMP: the humanoid's joints are hinges, so joint rotations are angles, not per-joint tangent/normal
pairs.

The discriminator input is a window of ``n >= 2`` consecutive frames (:func:`amp_observation`);
:func:`reference_sampler` preprocesses clips into one array of such windows and draws from it inside
``jit``.  Reference clips must be at the env's control rate (66.7 Hz for the Brax humanoid) so that
real and fake windows span the same time; :func:`reference_sampler` resamples them when given ``fps``.

For a simulated Brax MJX state call ``amp_features(state.q, state.qd)`` — it recomputes the end
effectors by forward kinematics.  Reading ``geom_xpos`` from the pipeline state instead
(:func:`amp_features_from_data`) is only consistent right after ``pipeline_init``/``mjx.forward``:
after ``mjx.step`` the positions are those of the state before the last integration.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.envs import humanoid
from jaxprior.stride.motion.clip import MotionClip, resample_clip
from jaxprior.envs import rotations as rot

_SIZES = (
    ("root_height", 1),
    ("root_rotation", 6),
    ("root_lin_vel", 3),
    ("root_ang_vel", 3),
    ("joint_pos", humanoid.NUM_JOINTS),
    ("joint_vel", humanoid.NUM_JOINTS),
    ("key_pos", 3 * len(humanoid.END_EFFECTORS)),
)
AMP_FEATURE_SLICES: dict[str, slice] = {}
_start = 0
for _name, _size in _SIZES:
    AMP_FEATURE_SLICES[_name] = slice(_start, _start + _size)
    _start += _size
#: Length of one frame's AMP feature vector.
AMP_FEATURE_SIZE = _start


def amp_features_from_kinematics(qpos, qvel, ee_pos):
    """AMP features ``(..., 62)`` from ``qpos (..., 24)``, ``qvel (..., 23)`` and end-effector centres
    ``ee_pos (..., 5, 3)`` in the world frame (rows as :data:`~jaxprior.envs.humanoid.END_EFFECTORS`)."""
    xp = rot.array_module(qpos, qvel, ee_pos)
    qpos, qvel, ee_pos = xp.asarray(qpos), xp.asarray(qvel), xp.asarray(ee_pos)
    if qpos.shape[-1] != humanoid.QPOS_SIZE or qvel.shape[-1] != humanoid.QVEL_SIZE or ee_pos.shape[-2:] != (len(humanoid.END_EFFECTORS), 3):
        raise ValueError(
            f"amp_features: expected qpos (..., {humanoid.QPOS_SIZE}), qvel (..., {humanoid.QVEL_SIZE}) and ee_pos "
            f"(..., {len(humanoid.END_EFFECTORS)}, 3), got {tuple(qpos.shape)}, {tuple(qvel.shape)}, {tuple(ee_pos.shape)}"
        )
    root_pos, root_quat = qpos[..., :3], rot.normalize(qpos[..., 3:7])
    heading_inv = rot.heading_quat_inv(root_quat)
    local_quat = rot.quat_mul(heading_inv, root_quat)
    lin = rot.quat_rotate(heading_inv, qvel[..., :3])
    ang = rot.quat_rotate(heading_inv, rot.quat_rotate(root_quat, qvel[..., 3:6]))  # body -> world -> heading
    rel = rot.quat_rotate(heading_inv[..., None, :], ee_pos - root_pos[..., None, :])
    return xp.concatenate(
        [
            root_pos[..., 2:3],
            rot.tan_norm(local_quat),
            lin,
            ang,
            qpos[..., 7:],
            qvel[..., 6:],
            rel.reshape(rel.shape[:-2] + (-1,)),
        ],
        axis=-1,
    )


def amp_features(qpos, qvel):
    """AMP features ``(..., 62)`` of humanoid states (forward kinematics by
    :func:`~jaxprior.envs.humanoid.tree_kinematics`); pure JAX, jit/vmap-able."""
    kin = humanoid.tree_kinematics(qpos)
    return amp_features_from_kinematics(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32), kin.ee_pos)


def amp_features_from_data(data):
    """AMP features from a MuJoCo ``MjData`` (after ``mj_forward``), an ``mjx.Data`` or a Brax MJX
    pipeline state, reading the simulator's own end-effector positions (``geom_xpos``)."""
    xp = jnp if isinstance(data.qpos, jax.Array) else np
    ee = xp.asarray(data.geom_xpos)[..., humanoid.END_EFFECTOR_GEOM_IDS, :]
    return amp_features_from_kinematics(xp.asarray(data.qpos), xp.asarray(data.qvel), ee)


def clip_features(clip: MotionClip) -> np.ndarray:
    """``(T, 62)`` AMP features of every frame of a reference clip (NumPy; offline)."""
    qpos = np.asarray(clip.qpos(), np.float32)
    kin = humanoid.tree_kinematics_host(qpos)
    return np.asarray(amp_features_from_kinematics(qpos, np.asarray(clip.qvel(), np.float32), kin.ee_pos), np.float32)


def amp_observation(frames, n: int = 2):
    """Stack ``n`` consecutive frames: ``(..., T, F) -> (..., T - n + 1, n * F)``.

    Row ``t`` is ``[f_t, f_{t+1}, ..., f_{t+n-1}]`` (oldest first), AMP's discriminator input for the
    transition(s) ending at ``t + n - 1``.
    """
    if n < 2:
        raise ValueError(f"amp_observation: n must be >= 2 (a transition), got {n}")
    xp = rot.array_module(frames)
    frames = xp.asarray(frames)
    t = frames.shape[-2]
    if t < n:
        raise ValueError(f"amp_observation: need at least n={n} frames, got {t} (shape {tuple(frames.shape)})")
    return xp.concatenate([frames[..., k : t - n + 1 + k, :] for k in range(n)], axis=-1)


@struct.dataclass
class ReferenceSampler:
    """Preprocessed reference windows for the discriminator (a pytree: pass it into ``jit``).

    Attributes:
      windows: ``(N, n * 62)`` float32, all ``n``-frame windows of all clips, clip after clip.
      clip_start: ``(C,)`` int32 index of each clip's first window in ``windows``.
      clip_count: ``(C,)`` int32 number of windows of each clip.
      n: frames per window (static).
      names: clip names (static).
    """

    windows: jax.Array
    clip_start: jax.Array
    clip_count: jax.Array
    n: int = struct.field(pytree_node=False)
    names: tuple[str, ...] = struct.field(pytree_node=False)

    @property
    def observation_size(self) -> int:
        return int(self.windows.shape[-1])

    def sample(self, key: jax.Array, batch_size: int) -> jax.Array:
        """``(batch_size, n * 62)`` windows: a clip uniformly at random, then a window of it uniformly,
        so that short clips are seen as often as long ones."""
        k_clip, k_win = jax.random.split(key)
        clip = jax.random.randint(k_clip, (batch_size,), 0, self.clip_count.shape[0])
        u = jax.random.uniform(k_win, (batch_size,))
        offset = jnp.minimum((u * self.clip_count[clip]).astype(jnp.int32), self.clip_count[clip] - 1)
        return self.windows[self.clip_start[clip] + offset]


def reference_sampler(
    clips: Mapping[str, MotionClip] | Sequence[MotionClip], n: int = 2, *, fps: float | None = None
) -> ReferenceSampler:
    """Preprocess reference clips into a :class:`ReferenceSampler` of ``n``-frame AMP windows.

    ``clips`` is a sequence or a name → clip mapping (e.g. :func:`jaxprior.stride.motion.motions.library`);
    with ``fps`` every clip is first resampled to that rate (use the env's control rate).
    """
    items = list(clips.values()) if isinstance(clips, Mapping) else list(clips)
    if not items:
        raise ValueError("reference_sampler: no clips given")
    windows, starts, counts, names = [], [], [], []
    total = 0
    for clip in items:
        if not isinstance(clip, MotionClip):
            raise TypeError(f"reference_sampler: expected MotionClip items, got {type(clip).__name__}")
        if fps is not None:
            clip = resample_clip(clip, fps)
        if clip.num_frames < n:
            raise ValueError(f"reference_sampler: clip {clip.name!r} has {clip.num_frames} frames, fewer than n={n}")
        w = amp_observation(clip_features(clip), n)
        windows.append(w)
        starts.append(total)
        counts.append(w.shape[0])
        names.append(clip.name)
        total += w.shape[0]
    return ReferenceSampler(
        windows=jnp.asarray(np.concatenate(windows), jnp.float32),
        clip_start=jnp.asarray(starts, jnp.int32),
        clip_count=jnp.asarray(counts, jnp.int32),
        n=n,
        names=tuple(names),
    )
