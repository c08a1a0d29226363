"""JAX-native pixel games for DART (thesis ch. 3) through the :class:`~jaxprior.core.env.Env` protocol.

* **MinAtar** (Young & Tian 2019, "MinAtar: An Atari-Inspired Testbed for Thorough and Reproducible
  Reinforcement Learning Experiments"): Breakout, Asterix, Freeway and SpaceInvaders as 10 x 10 x c binary
  frames (one channel per kind of object), the games' step functions from ``gymnax`` 1.1.0 (pinned in
  ``constraints.txt``; installed by ``make setup`` without its declared ``gymnasium<1.4`` bound, since the rest
  of the project needs gymnasium 1.4.0 and gymnax imports gymnasium only for its space conversions, which we
  do not use: ``tests/test_minatar.py`` runs every game under our gymnasium).
* **PixelCatch**: our own 8 x 8 x 2 pixel game for the DART learning test (``tests/test_dart_learning.py``):
  a ball falls one row per step from a random column of the top row, the paddle in the bottom row moves
  left / stays / moves right; the episode ends when the ball reaches the bottom row (7 steps), with reward +1
  if the paddle is under it and -1 otherwise. A uniform-random policy scores about -0.6 (the paddle starts in
  a random column and a random walk of 7 steps rarely meets the ball), the optimal policy +1. It is smaller
  than MinAtar's frames so that the learning test's DART fits minutes on 2 cores (K = 16 tokens a frame).

How the MinAtar games are run, and what differs from the MinAtar paper's settings:

* **Sticky actions** with probability ``sticky_actions`` = 0.1 (the MinAtar paper's default, as in the
  original Python package): with that probability the previous action is repeated instead of the chosen
  one. gymnax does not implement them; this wrapper does (the env state carries the last action and a key).
* **Episode ends.** ``terminated`` is the game's own end (ball lost, hit by an enemy); the time limit is
  not folded into it: gymnax's ``step_env`` applies none, and :func:`episode_length` gives the limit that
  :func:`jaxprior.core.env.vec_step` (and DART's :class:`jaxprior.dart.jax_env.JaxPixelBatch`) apply as a
  truncation: gymnax's defaults (Breakout, Asterix, SpaceInvaders 1,000 steps; Freeway 2,500, where the
  original MinAtar Freeway ends the game at 2,500 frames as a termination: here it is a truncation, since the
  frame shows no clock).
* **Actions:** the minimal action set of each game (gymnax's ``use_minimal_action_set=True``): Breakout 3,
  Asterix 5, Freeway 3, SpaceInvaders 4 (MinAtar's full set has 6 actions).
* **Observation:** ``obs`` is the frame flattened to ``(10 * 10 * c,)`` float32 in {0, 1} (the protocol's flat
  observation, what PPO's MLP reads); :attr:`frame_shape` is ``(10, 10, c)``, and :func:`frame_uint8` turns an
  observation into the uint8 {0, 255} frame that DART's tokenizer and replay store.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxprior.core.env import EnvState

#: MinAtar games (gymnax ids ``<Name>-MinAtar``) and our own catch game, by the name DART's ``game`` uses.
GAMES: dict[str, str] = {
    "MinAtar-Breakout": "Breakout-MinAtar",
    "MinAtar-Asterix": "Asterix-MinAtar",
    "MinAtar-Freeway": "Freeway-MinAtar",
    "MinAtar-SpaceInvaders": "SpaceInvaders-MinAtar",
    "PixelCatch": "",
}

#: Time limit (agent steps) of each game's episode, applied as a truncation (module docstring).
EPISODE_LENGTH: dict[str, int] = {
    "MinAtar-Breakout": 1000, "MinAtar-Asterix": 1000, "MinAtar-Freeway": 2500, "MinAtar-SpaceInvaders": 1000,
    "PixelCatch": 8,
}


def episode_length(game: str) -> int:
    """The time limit of ``game``'s episodes in agent steps (a truncation, module docstring)."""
    return EPISODE_LENGTH[game]


def frame_uint8(obs: jax.Array, frame_shape: tuple[int, int, int]) -> jax.Array:
    """Flat {0, 1} observations ``(..., H*W*C)`` as uint8 {0, 255} frames ``(..., H, W, C)``."""
    return (obs.reshape(obs.shape[:-1] + tuple(frame_shape)) * 255.0).astype(jnp.uint8)


@struct.dataclass
class _Inner:
    game: object  # the gymnax state (or PixelCatch's ball / paddle positions)
    last_action: jax.Array  # () int32, for sticky actions
    key: jax.Array  # (2,) uint32 stream of the game's randomness


class MinAtarEnv:
    """One MinAtar game (gymnax's step function) as a pure single-world :class:`~jaxprior.core.env.Env`."""

    discrete = True

    def __init__(self, game: str = "MinAtar-Breakout", *, sticky_actions: float = 0.1):
        if game not in GAMES or game == "PixelCatch":
            raise ValueError(f"MinAtarEnv: expected one of {[g for g in GAMES if g != 'PixelCatch']}, got {game!r}")
        if not 0.0 <= sticky_actions < 1.0:
            raise ValueError(f"MinAtarEnv: sticky_actions must be in [0, 1), got {sticky_actions}")
        import gymnax

        self.game = game
        self.sticky_actions = float(sticky_actions)
        self._env, params = gymnax.make(GAMES[game])
        # no time limit inside gymnax (step_env applies none; the wrapper's episode_length truncates)
        self._params = params
        self.frame_shape = tuple(int(s) for s in self._env.observation_space(params).shape)
        self.observation_size = int(self.frame_shape[0] * self.frame_shape[1] * self.frame_shape[2])
        self.action_size = int(self._env.num_actions)

    def _obs(self, o):
        return jnp.asarray(o, jnp.float32).reshape(-1)

    def reset(self, key: jax.Array) -> EnvState:
        k_reset, k_stream = jax.random.split(key)
        obs, gs = self._env.reset_env(k_reset, self._params)
        inner = _Inner(game=gs, last_action=jnp.zeros((), jnp.int32), key=k_stream)
        return EnvState(inner=inner, obs=self._obs(obs), reward=jnp.zeros((), jnp.float32),
                        terminated=jnp.zeros((), jnp.float32), info={})

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        inner = state.inner
        key, k_sticky, k_step = jax.random.split(inner.key, 3)
        action = jnp.asarray(action, jnp.int32)
        if self.sticky_actions > 0:
            action = jnp.where(jax.random.uniform(k_sticky) < self.sticky_actions, inner.last_action, action)
        obs, gs, reward, done, _ = self._env.step_env(k_step, inner.game, action, self._params)
        return EnvState(inner=_Inner(game=gs, last_action=action, key=key), obs=self._obs(obs),
                        reward=jnp.asarray(reward, jnp.float32), terminated=jnp.asarray(done, jnp.float32), info={})


@struct.dataclass
class _Catch:
    ball_x: jax.Array
    ball_y: jax.Array
    paddle: jax.Array


class PixelCatch:
    """Our own 8 x 8 x 2 catch game (module docstring): channel 0 the ball, channel 1 the paddle.

    Actions: 0 left, 1 stay, 2 right. An episode lasts 7 steps (the ball falls from row 0 to row 7).
    """

    discrete = True
    size = 8
    frame_shape = (8, 8, 2)
    observation_size = 128
    action_size = 3
    game = "PixelCatch"

    def _frame(self, s: _Catch) -> jax.Array:
        f = jnp.zeros(self.frame_shape, jnp.float32)
        f = f.at[s.ball_y, s.ball_x, 0].set(1.0)
        f = f.at[self.size - 1, s.paddle, 1].set(1.0)
        return f.reshape(-1)

    def reset(self, key: jax.Array) -> EnvState:
        kb, kp = jax.random.split(key)
        s = _Catch(ball_x=jax.random.randint(kb, (), 0, self.size), ball_y=jnp.zeros((), jnp.int32),
                   paddle=jax.random.randint(kp, (), 0, self.size))
        return EnvState(inner=s, obs=self._frame(s), reward=jnp.zeros((), jnp.float32),
                        terminated=jnp.zeros((), jnp.float32), info={})

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        s = state.inner
        paddle = jnp.clip(s.paddle + jnp.asarray(action, jnp.int32) - 1, 0, self.size - 1)
        ball_y = s.ball_y + 1
        end = ball_y >= self.size - 1
        reward = jnp.where(end, jnp.where(paddle == s.ball_x, 1.0, -1.0), 0.0).astype(jnp.float32)
        s2 = _Catch(ball_x=s.ball_x, ball_y=jnp.minimum(ball_y, self.size - 1), paddle=paddle)
        return EnvState(inner=s2, obs=self._frame(s2), reward=reward, terminated=end.astype(jnp.float32), info={})


def make(game: str, **kwargs):
    """The :class:`~jaxprior.core.env.Env` of ``game`` (a key of :data:`GAMES`)."""
    if game == "PixelCatch":
        return PixelCatch()
    return MinAtarEnv(game, **kwargs)


__all__ = ["GAMES", "EPISODE_LENGTH", "MinAtarEnv", "PixelCatch", "episode_length", "frame_uint8", "make"]
