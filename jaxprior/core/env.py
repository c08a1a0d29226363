"""The environment interface every jaxprior trainer drives, and the batched auto-reset layer.

An :class:`Env` is a pure, single-world environment: ``reset(key) -> EnvState`` and
``step(state, action) -> EnvState``.  Trainers never call it directly; they go through
:func:`vec_reset` / :func:`vec_step`, which ``vmap`` the env over ``num_envs`` worlds, count
episode steps, apply the time limit, and reset finished worlds with fresh keys *inside* the compiled
rollout.  :func:`vec_step` also returns the *final* observation of every transition before any reset,
so that learners can bootstrap through time-limit truncation correctly (Pardo et al. 2018,
"Time Limits in Reinforcement Learning") instead of treating a truncation as a termination.

Auto-reset computes a fresh reset for every world on every step and selects it with ``where``
(``vmap`` turns a ``cond`` into both branches anyway).  Brax's own ``AutoResetWrapper`` instead replays
the first state of the episode, which is cheaper but makes every later episode of a world start from
the same state; we keep fresh random starts, at the cost of one reset per step.
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvState:
    """State of one world.

    Attributes:
      inner: the simulator's own state (e.g. a Brax ``State``/MJX data), any pytree.
      obs: observation after the last reset/step, shape ``(observation_size,)``.
      reward: reward of the last step (scalar float32).
      terminated: 1.0 if the last step reached a terminal state (no bootstrap).
      info: per-step quantities an env exposes to reward hooks (dict of arrays, fixed keys).
    """

    inner: Any
    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    info: dict = struct.field(default_factory=dict)


class Env(Protocol):
    """A pure single-world environment (JAX-traceable ``reset``/``step``)."""

    observation_size: int
    action_size: int
    #: ``True`` for a categorical action space of ``action_size`` choices.
    discrete: bool

    def reset(self, key: jax.Array) -> EnvState: ...

    def step(self, state: EnvState, action: jax.Array) -> EnvState: ...


@struct.dataclass
class VecState:
    """Batched worlds with auto-reset bookkeeping; every leaf has leading axis ``num_envs``."""

    env: EnvState
    key: jax.Array  # (num_envs, 2) uint32: each world's own reset key stream
    steps: jax.Array  # (num_envs,) int32 steps since the world's last reset
    episode_return: jax.Array  # (num_envs,) return accumulated in the running episode
    last_return: jax.Array  # (num_envs,) return of the world's last finished episode
    last_length: jax.Array  # (num_envs,) length of the world's last finished episode

    @property
    def obs(self) -> jax.Array:
        return self.env.obs


@struct.dataclass
class StepOut:
    """What one batched step produced, before the auto-reset replaced finished worlds."""

    final_obs: jax.Array  # (B, obs) true next observation s'_t of the transition
    reward: jax.Array  # (B,)
    terminated: jax.Array  # (B,) float 1.0 = terminal s'_t
    truncated: jax.Array  # (B,) float 1.0 = time limit hit (and not terminal)
    done: jax.Array  # (B,) float, terminated or truncated
    info: dict  # the env's per-step info of the stepped (pre-reset) worlds


def vec_reset(env: Env, key: jax.Array, num_envs: int) -> VecState:
    """Reset ``num_envs`` worlds with independent keys."""
    if num_envs < 1:
        raise ValueError(f"vec_reset: num_envs must be >= 1, got {num_envs}")
    k_reset, k_stream = jax.random.split(key)
    states = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
    zeros = jnp.zeros((num_envs,), jnp.float32)
    return VecState(
        env=states,
        key=jax.random.split(k_stream, num_envs),
        steps=jnp.zeros((num_envs,), jnp.int32),
        episode_return=zeros,
        last_return=zeros,
        last_length=jnp.zeros((num_envs,), jnp.int32),
    )


def vec_step(env: Env, vs: VecState, action: jax.Array, *, episode_length: int) -> tuple[VecState, StepOut]:
    """Step every world, apply the time limit ``episode_length`` and auto-reset finished worlds.

    Returns the new batched state and a :class:`StepOut` describing the transitions.
    """
    num_envs = vs.steps.shape[0]
    if action.shape[0] != num_envs:
        raise ValueError(f"vec_step: action must have leading dim num_envs={num_envs}, got shape {action.shape}")
    stepped = jax.vmap(env.step)(vs.env, action)
    steps = vs.steps + 1
    terminated = stepped.terminated.astype(jnp.float32)
    truncated = jnp.where(terminated > 0, 0.0, (steps >= episode_length).astype(jnp.float32))
    done = jnp.maximum(terminated, truncated)
    ep_return = vs.episode_return + stepped.reward

    keys = jax.vmap(jax.random.split)(vs.key)  # (B, 2, 2)
    fresh = jax.vmap(env.reset)(keys[:, 0])
    is_done = done > 0

    def pick(new, old):
        mask = is_done.reshape(is_done.shape + (1,) * (new.ndim - 1))
        return jnp.where(mask, new, old)

    next_env = jax.tree.map(pick, fresh, stepped)
    out = StepOut(
        final_obs=stepped.obs,
        reward=stepped.reward,
        terminated=terminated,
        truncated=truncated,
        done=done,
        info=stepped.info,
    )
    new_vs = VecState(
        env=next_env,
        key=keys[:, 1],
        steps=jnp.where(is_done, 0, steps),
        episode_return=jnp.where(is_done, 0.0, ep_return),
        last_return=jnp.where(is_done, ep_return, vs.last_return),
        last_length=jnp.where(is_done, steps, vs.last_length),
    )
    return new_vs, out
