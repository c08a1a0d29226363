"""A tiny pure-JAX environment: a point on a line that must be brought to the origin.

It exists for fast tests and as the smallest example of the :class:`~jaxprior.core.env.Env` protocol:
state ``x`` starts uniform in ``[-1, 1]``; a continuous action ``a ∈ [-1, 1]`` (or one of 3 discrete
actions: left, stay, right) moves ``x`` by ``0.1·a``; reward ``1 − |x|``; the episode terminates when
``|x| > 2`` (pushed off the line).  The optimal return over an ``episode_length`` of ``L`` approaches ``L``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxprior.core.env import EnvState


class PointEnv:
    observation_size = 2  # (x, previous action)

    def __init__(self, discrete: bool = False, limit: float = 2.0):
        self.discrete = discrete
        self.action_size = 3 if discrete else 1
        self.limit = limit

    def reset(self, key: jax.Array) -> EnvState:
        x = jax.random.uniform(key, (), minval=-1.0, maxval=1.0)
        return EnvState(
            inner=x,
            obs=jnp.stack([x, 0.0]),
            reward=jnp.zeros(()),
            terminated=jnp.zeros(()),
            info={"distance": jnp.abs(x)},
        )

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        a = (action.astype(jnp.float32) - 1.0) if self.discrete else jnp.clip(action[0], -1.0, 1.0)
        x = state.inner + 0.1 * a
        return EnvState(
            inner=x,
            obs=jnp.stack([x, a]),
            reward=1.0 - jnp.abs(x),
            terminated=(jnp.abs(x) > self.limit).astype(jnp.float32),
            info={"distance": jnp.abs(x)},
        )
