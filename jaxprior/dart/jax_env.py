"""A JAX-native :class:`~jaxprior.core.env.Env` as the batched env DART's agent drives (no host callback).

:class:`jaxprior.dart.agent.DartAgent` steps its emulators through a batch interface, ``reset(key) -> state`` /
``step(state, actions) -> state`` on ``N`` worlds, whose state has ``obs`` (N, H, W, C) uint8 frames, ``reward``,
``terminated`` / ``truncated`` bool flags and ``info["episode_return"]`` (what :class:`jaxprior.envs.atari.AtariEnv`
gives through ``io_callback``). :class:`JaxPixelBatch` gives the same for a pure single-world ``Env``
(e.g. :mod:`jaxprior.envs.minatar`): :func:`~jaxprior.core.env.vec_reset` / :func:`~jaxprior.core.env.vec_step`
over the ``N`` worlds with the game's time limit as a truncation and auto-reset inside the compiled program;
the observation after an episode end is the next episode's first frame, as for the host emulators. Everything
is traceable, so collection, training and evaluation compile into one program
(:meth:`jaxprior.dart.agent.DartAgent.run_epochs`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxprior.core import env as envlib


@struct.dataclass
class JaxBatchState:
    """The batched worlds (``vec``) and what the agent reads of them after a reset / step."""

    vec: envlib.VecState
    obs: jax.Array  # (N, H, W, C) uint8
    reward: jax.Array  # (N,) float32
    terminated: jax.Array  # (N,) bool
    truncated: jax.Array  # (N,) bool
    info: dict


class JaxPixelBatch:
    """``num_envs`` worlds of a pure pixel ``Env`` with a ``frame_shape`` (module docstring)."""

    jax_native = True

    def __init__(self, env, num_envs: int, episode_length: int, seed: int = 0):
        if num_envs < 1 or episode_length < 1:
            raise ValueError(f"JaxPixelBatch: num_envs and episode_length must be >= 1, got {num_envs}, "
                             f"{episode_length}")
        self.env = env
        self.num_envs = int(num_envs)
        self.episode_length = int(episode_length)
        self.seed = int(seed)
        self.frame_shape = tuple(env.frame_shape)
        self.action_size = int(env.action_size)

    def _frames(self, obs):
        return (obs.reshape(obs.shape[:-1] + self.frame_shape) * 255.0).astype(jnp.uint8)

    def reset(self, key: jax.Array) -> JaxBatchState:
        """Fresh worlds; ``key`` is folded with the batch's ``seed`` (train and test batches differ by seed)."""
        vs = envlib.vec_reset(self.env, jax.random.fold_in(key, self.seed), self.num_envs)
        n = self.num_envs
        return JaxBatchState(vec=vs, obs=self._frames(vs.obs), reward=jnp.zeros((n,), jnp.float32),
                             terminated=jnp.zeros((n,), bool), truncated=jnp.zeros((n,), bool),
                             info={"episode_return": jnp.zeros((n,), jnp.float32)})

    def step(self, state: JaxBatchState, action: jax.Array) -> JaxBatchState:
        vs, out = envlib.vec_step(self.env, state.vec, action, episode_length=self.episode_length)
        done = out.done > 0
        ret = jnp.where(done, vs.last_return, vs.episode_return)  # the finished episode's return at its end
        return JaxBatchState(vec=vs, obs=self._frames(vs.obs), reward=out.reward.astype(jnp.float32),
                             terminated=out.terminated > 0, truncated=out.truncated > 0,
                             info={"episode_return": ret})

    def abstract_state(self) -> JaxBatchState:
        """Shapes / dtypes of :meth:`reset`'s state (a checkpoint's restore target)."""
        return jax.eval_shape(self.reset, jax.random.PRNGKey(0))


def random_returns(env, episodes: int, episode_length: int, key: jax.Array) -> jax.Array:
    """Returns of the first episode of each of ``episodes`` worlds under a uniform-random policy (the same
    "first episode of every env" rule as DART's evaluation), as a ``(episodes,)`` array; jit-compiled."""
    batch = JaxPixelBatch(env, episodes, episode_length)

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = batch.reset(k_reset)
        zeros = jnp.zeros((episodes,), jnp.float32)

        def body(c, k):
            state, done, score = c
            action = jax.random.randint(k, (episodes,), 0, batch.action_size)
            state = batch.step(state, action)
            end = state.terminated | state.truncated
            score = jnp.where(end & ~done, state.info["episode_return"], score)
            return (state, done | end, score), None

        (_, done, score), _ = jax.lax.scan(body, (state, jnp.zeros((episodes,), bool), zeros),
                                           jax.random.split(k_act, episode_length))
        return score, done

    score, done = run(key)
    return score
