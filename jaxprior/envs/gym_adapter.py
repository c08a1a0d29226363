"""A ``gymnasium.Env`` over any jaxprior :class:`~jaxprior.core.env.Env`, for use from Gymnasium code.

:class:`JaxGymnasiumEnv` runs one world of a pure JAX env behind Gymnasium's stateful API: ``reset``
and ``step`` are jitted once and called with the single world's state, and everything returned is a
fresh NumPy value (observation ``float32`` array, ``float`` reward, ``bool`` flags, an ``info`` dict of
NumPy scalars/arrays).  Spaces: a continuous env gets ``Box(-1, 1, (action_size,), float32)`` (the
jaxprior convention for actions); a discrete one ``Discrete(action_size)``.  The observation space is
``Box(-inf, inf)`` unless the env declares finite ``observation_low``/``observation_high``.

Time limit: ``truncated`` becomes ``True`` after ``episode_length`` steps without termination, as
:func:`jaxprior.core.env.vec_step` does for batched worlds.  Seeding: ``reset(seed=s)`` reseeds the
env's ``np_random`` (Gymnasium's generator) and the JAX key of every later reset is drawn from it, so
``reset(seed=s)`` is reproducible and an unseeded ``reset()`` continues the stream.

Registered ids (:data:`GYM_IDS`, registered when this module is imported): the chapter-2 excavator is
``gymnasium.make("jaxprior.envs.gym_adapter:jaxprior/Excavator-v0")`` (Gymnasium imports the module named before
the colon), or ``gymnasium.make("jaxprior/Excavator-v0")`` once this module is imported; keyword arguments go to
:class:`~jaxprior.envs.excavator.env.ExcavatorConfig`, plus ``seed`` and ``episode_length``.
"""

from __future__ import annotations

from typing import Any, Optional

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces


def _to_numpy(tree) -> Any:
    """Copy a pytree of device arrays into fresh NumPy arrays (0-d arrays become NumPy scalars)."""

    def conv(x):
        a = np.array(x)  # always a copy: returned data must never alias earlier returns
        return a[()] if a.ndim == 0 else a

    return jax.tree.map(conv, jax.device_get(tree))


class JaxGymnasiumEnv(gymnasium.Env):
    """Gymnasium view of one world of a jaxprior ``Env`` (see the module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, env, *, episode_length: int, seed: Optional[int] = None):
        for attr in ("reset", "step", "observation_size", "action_size"):
            if not hasattr(env, attr):
                raise TypeError(f"JaxGymnasiumEnv: env {type(env).__name__} lacks {attr!r}; expected a jaxprior Env")
        if not isinstance(episode_length, (int, np.integer)) or isinstance(episode_length, bool) or episode_length < 1:
            raise ValueError(f"JaxGymnasiumEnv: episode_length must be a positive int, got {episode_length!r}")
        self.env = env
        self.episode_length = int(episode_length)
        self.discrete = bool(getattr(env, "discrete", False))
        obs_n = int(env.observation_size)
        low = np.asarray(getattr(env, "observation_low", -np.inf), np.float32) * np.ones(obs_n, np.float32)
        high = np.asarray(getattr(env, "observation_high", np.inf), np.float32) * np.ones(obs_n, np.float32)
        self.observation_space = spaces.Box(low, high, (obs_n,), np.float32)
        if self.discrete:
            self.action_space = spaces.Discrete(int(env.action_size))
        else:
            self.action_space = spaces.Box(-1.0, 1.0, (int(env.action_size),), np.float32)
        self._reset = jax.jit(env.reset)
        self._step = jax.jit(env.step)
        self._state = None
        self._t = 0
        if seed is not None:  # seeds np_random now; the first reset() without a seed then uses it
            super().reset(seed=seed)

    def _key(self) -> jax.Array:
        seed = int(self.np_random.integers(0, 2**31 - 1))
        return jax.random.PRNGKey(seed)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        self._state = self._reset(self._key())
        self._t = 0
        return self._observe(), _to_numpy(self._state.info)

    def _observe(self) -> np.ndarray:
        return np.array(self._state.obs, dtype=np.float32)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("JaxGymnasiumEnv.step: call reset() before step()")
        if self.discrete:
            a = np.asarray(action)
            if a.shape not in ((), (1,)) or not np.issubdtype(a.dtype, np.integer):
                raise ValueError(f"JaxGymnasiumEnv.step: expected an integer action in [0, {self.action_space.n}), got {action!r}")
            a = jnp.asarray(int(a.reshape(())), jnp.int32)
        else:
            a = np.asarray(action, np.float32)
            if a.shape != self.action_space.shape:
                raise ValueError(f"JaxGymnasiumEnv.step: expected an action of shape {self.action_space.shape}, got {a.shape}")
            a = jnp.asarray(a)
        self._state = self._step(self._state, a)
        self._t += 1
        terminated = bool(np.asarray(self._state.terminated) > 0)
        truncated = (not terminated) and self._t >= self.episode_length
        return self._observe(), float(np.asarray(self._state.reward)), terminated, truncated, _to_numpy(self._state.info)

    def close(self):
        self._state = None


def make_excavator(*, seed: Optional[int] = None, episode_length: Optional[int] = None, **config) -> JaxGymnasiumEnv:
    """The MJX excavator (thesis ch. 2) as a Gymnasium env: ``config`` are :class:`ExcavatorConfig` fields."""
    from jaxprior.envs.excavator.env import EPISODE_LENGTH, ExcavatorConfig, ExcavatorEnv

    env = ExcavatorEnv(ExcavatorConfig(**config) if config else None)
    return JaxGymnasiumEnv(env, episode_length=episode_length or EPISODE_LENGTH, seed=seed)


#: Gymnasium id -> entry point (``module:function``) of every env jaxprior registers.
GYM_IDS = {"jaxprior/Excavator-v0": "jaxprior.envs.gym_adapter:make_excavator"}


def register_envs() -> None:
    """Register :data:`GYM_IDS` with Gymnasium (idempotent; runs when this module is imported)."""
    for env_id, entry_point in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)


register_envs()
