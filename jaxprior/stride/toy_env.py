"""A toy env for STRIDE's tests and quick checks (not a thesis experiment): :class:`StyleToyEnv`, the smallest
pure-JAX env with the humanoid task env's observation layout and an AMP window, and :func:`toy_reference`,
a behaviour's reference windows on it. ``CurriculumConfig(env="toy")`` trains on it.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core.env import EnvState
from jaxprior.stride.motion.amp_obs import ReferenceSampler
from jaxprior.stride.motion.gaits import BEHAVIOURS, canonical_behaviour

__all__ = ["StyleToyEnv", "toy_reference"]


_TOY_SPEED = {b: s for b, s in zip(BEHAVIOURS, (1.0, 0.6, 0.5, 0.4, 0.3, 0.45, 0.7, 0.5))}
_TOY_POSTURE = {b: z for b, z in zip(BEHAVIOURS, (0.0, 0.3, -0.2, -0.6, 0.2, -0.4, 0.5, 0.0))}


class StyleToyEnv:
    """A point mass with a posture coordinate: the smallest env with STRIDE's inputs and an AMP window.

    State: planar velocity ``v`` and posture ``z``. Action ``a ∈ [-1, 1]^3``: ``v ← 0.5 v + 0.5 a_xy``,
    ``z ← 0.5 z + 0.5 a_z``. Frame ``X_t = [v_x, v_y, z]``; goal ``g = [cos θ*, sin θ*, v*]`` (a heading task,
    drawn at reset); ``obs = [X_{t-n..t}, g]`` like :class:`~jaxprior.stride.task_env.HumanoidTaskEnv`.
    Task reward ``exp(-4 (v* - d*·v)²)``; no termination. Style features per frame ``[|v|, z]``, and
    ``info["amp_obs"]`` is the window of the last ``amp_frames`` of them (oldest first). A behaviour's
    reference (:func:`toy_reference`) holds windows at that behaviour's speed and posture.
    """

    discrete = False
    frame_size = 3
    goal_size = 3
    action_size = 3

    def __init__(self, window_frames: int = 4, amp_frames: int = 2):
        self.window_frames = int(window_frames)
        self.amp_frames = int(amp_frames)
        self.observation_size = self.window_frames * self.frame_size + self.goal_size
        self.amp_observation_size = 2 * self.amp_frames

    def stride_sizes(self) -> dict:
        return dict(frame_size=3, goal_size=3, action_size=3, window_frames=self.window_frames)

    def _obs(self, window, goal):
        return jnp.concatenate([window.reshape(-1), goal])

    def reset(self, key: jax.Array) -> EnvState:
        k_dir, k_speed = jax.random.split(key)
        ang = jax.random.uniform(k_dir, (), minval=-math.pi, maxval=math.pi)
        speed = jax.random.uniform(k_speed, (), minval=0.3, maxval=1.0)
        goal = jnp.stack([jnp.cos(ang), jnp.sin(ang), speed])
        window = jnp.zeros((self.window_frames, 3))
        amp = jnp.zeros((self.amp_frames, 2))
        inner = {"v": jnp.zeros((2,)), "z": jnp.zeros(()), "goal": goal, "window": window, "amp": amp}
        return EnvState(inner=inner, obs=self._obs(window, goal), reward=jnp.zeros(()), terminated=jnp.zeros(()),
                        info={"amp_obs": amp.reshape(-1)})

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        s = state.inner
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)
        v = 0.5 * s["v"] + 0.5 * a[:2]
        z = 0.5 * s["z"] + 0.5 * a[2]
        window = jnp.concatenate([s["window"][1:], jnp.concatenate([v, z[None]])[None]], axis=0)
        amp = jnp.concatenate([s["amp"][1:], jnp.stack([jnp.linalg.norm(v), z])[None]], axis=0)
        goal = s["goal"]
        r = jnp.exp(-4.0 * (goal[2] - jnp.dot(goal[:2], v)) ** 2)
        inner = {"v": v, "z": z, "goal": goal, "window": window, "amp": amp}
        return EnvState(inner=inner, obs=self._obs(window, goal), reward=r.astype(jnp.float32),
                        terminated=jnp.zeros(()), info={"amp_obs": amp.reshape(-1)})


def toy_reference(behaviour: str, amp_frames: int = 2, num_windows: int = 256, seed: int = 0) -> ReferenceSampler:
    """Reference windows of :class:`StyleToyEnv` for a behaviour: speed and posture near its own values."""
    name = canonical_behaviour(behaviour)
    rng = np.random.default_rng(seed + BEHAVIOURS.index(name))
    speed = _TOY_SPEED[name] + 0.02 * rng.standard_normal((num_windows, amp_frames))
    posture = _TOY_POSTURE[name] + 0.02 * rng.standard_normal((num_windows, amp_frames))
    windows = np.stack([speed, posture], axis=-1).reshape(num_windows, 2 * amp_frames)
    return ReferenceSampler(
        windows=jnp.asarray(windows, jnp.float32),
        clip_start=jnp.zeros((1,), jnp.int32),
        clip_count=jnp.full((1,), num_windows, jnp.int32),
        n=amp_frames,
        names=(name,),
    )
