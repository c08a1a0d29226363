"""Crafter (Hafner 2021) as a host-side batch driven from compiled JAX code (thesis §3.4.4, Table 3.3).

DART is evaluated on Crafter (Hafner, "Benchmarking the Spectrum of Agent Capabilities", 2021; the
thesis cites it as Hafner 2022) in the low-data regime of 1M environment steps (thesis Table 3.3, which
reports the episode *return*: DreamerV3 11.7, IRIS 9.23, DART 12.2). The environment is the reference
implementation, the ``crafter`` package (1.8.3), with its defaults: a 64×64 world, a 9×9 local view
(7×9 of terrain plus 2 rows of inventory), 64×64 RGB observations, 17 discrete actions, episodes of at
most 10,000 steps that also end when the player's health reaches 0.

Reward (crafter's own): +1 the first time each of the 22 achievements is unlocked in an episode, plus
``Δhealth / 10`` every step. ``terminated`` marks death (crafter's ``discount == 0``), ``truncated`` the
10,000-step limit, so a bootstrapping learner can tell the two apart (crafter itself reports one
``done``).

The **Crafter score** (Hafner 2021, Eq. 1) aggregates the success rates ``s_i ∈ [0, 100]`` (percent of
episodes in which achievement ``i`` was unlocked at least once) with a geometric mean offset by one,

    S = exp( (1/N) Σ_i ln(1 + s_i) ) − 1,    N = 22,

so that rare, hard achievements weigh as much as common ones; :func:`crafter_score` is that formula and
:func:`score_from_episodes` computes it from per-episode achievement sets. Hafner computes the success
rates over all episodes played during the 1M training steps; which episodes to feed in is the caller's
choice.

Two layers, mirroring :mod:`jaxprior.envs.atari` (the DART trainer can take either):

:class:`CrafterBatch`
    ``num_envs`` ``crafter.Env`` instances stepped in turn on the host (numpy in, numpy out) with
    auto-reset. Stepping costs ~1 ms per env-step (rendering); a reset costs ~0.2 s (32×32 world) to
    ~0.8 s (the default 64×64 world) on the 2-core CPU, dominated by crafter's pure-Python world
    generation.

:class:`CrafterEnv`
    The JAX-side view: ``reset(key)`` / ``step(state, actions)`` call the host batch through
    ``jax.experimental.io_callback(..., ordered=True)`` with fixed result shapes — the whole batch in
    one callback per step — so a rollout is one compiled ``lax.scan`` (:meth:`CrafterEnv.collect`, same
    signature and :class:`~jaxprior.envs.atari.Trajectory` type as :meth:`AtariEnv.collect`). Not
    vmappable and not replayable from a stale state (the worlds live on the host).

Seeding and determinism: env ``i`` of a batch seeded with ``seed`` is ``crafter.Env(seed=s_i)`` with
``s_i = SeedSequence(seed, spawn_key=(i,)).generate_state(1)[0] >> 1`` (a 31-bit int). Crafter derives
the world of its ``k``-th episode from ``hash((s_i, k))`` — integer-tuple hashing, which Python does not
randomise — and all in-episode randomness (mobs, spawning) from that world's RNG, so a seed and an
action sequence fix every observation.

Checkpoints: :meth:`CrafterBatch.snapshot` pickles every ``crafter.Env`` (world, mobs, RNG, episode
counter; ~100 kB each) with the running counters; :meth:`CrafterBatch.restore` continues bit-identically.

Deviations, and why:

* ``terminated``/``truncated`` split crafter's single ``done`` (see above); crafter's ``info`` dict is
  reduced to fixed-shape arrays (achievements unlocked so far as a ``(22,)`` bool vector in the fixed
  order :data:`ACHIEVEMENTS`, the inventory as ``(16,)`` int32 in :data:`INVENTORY` order); the
  semantic map and player position are not passed to JAX.
* The world ``area`` and episode ``length`` are configurable (defaults are crafter's); tests use a small
  world only to keep world generation cheap — results must use the defaults.
"""

from __future__ import annotations

import dataclasses
import pickle
import time
from collections.abc import Callable, Iterable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxprior.core.config import ConfigError, field, to_dict, validate
from jaxprior.envs.atari import HostBatchEnv, Trajectory, _key_words, _words_to_seed

__all__ = [
    "ACHIEVEMENTS",
    "ACTIONS",
    "INVENTORY",
    "CrafterConfig",
    "CrafterBatch",
    "CrafterEnv",
    "CrafterState",
    "Trajectory",
    "crafter_score",
    "success_rates",
    "score_from_episodes",
    "finished_episodes",
    "random_baseline",
]

#: The 22 achievements of Crafter (Hafner 2021, Fig. 4), in crafter's own (alphabetical) order.
ACHIEVEMENTS = (
    "collect_coal", "collect_diamond", "collect_drink", "collect_iron", "collect_sapling",
    "collect_stone", "collect_wood", "defeat_skeleton", "defeat_zombie", "eat_cow", "eat_plant",
    "make_iron_pickaxe", "make_iron_sword", "make_stone_pickaxe", "make_stone_sword",
    "make_wood_pickaxe", "make_wood_sword", "place_furnace", "place_plant", "place_stone",
    "place_table", "wake_up",
)  # fmt: skip

#: The 17 actions, index = action id (crafter's ``data.yaml`` order).
ACTIONS = (
    "noop", "move_left", "move_right", "move_up", "move_down", "do", "sleep", "place_stone",
    "place_table", "place_furnace", "place_plant", "make_wood_pickaxe", "make_stone_pickaxe",
    "make_iron_pickaxe", "make_wood_sword", "make_stone_sword", "make_iron_sword",
)  # fmt: skip

#: The 16 inventory entries (vitals first), crafter's ``data.yaml`` order.
INVENTORY = (
    "health", "food", "drink", "energy", "sapling", "wood", "stone", "coal", "iron", "diamond",
    "wood_pickaxe", "stone_pickaxe", "iron_pickaxe", "wood_sword", "stone_sword", "iron_sword",
)  # fmt: skip

#: Keys of the per-step ``info`` of :class:`CrafterBatch` / :class:`CrafterEnv`: (trailing shape, dtype).
INFO_SPECS = {
    "episode_return": ((), np.float32),  # return of the episode up to and including this step
    "episode_length": ((), np.int32),  # steps of that episode, this one included
    "achievements": ((len(ACHIEVEMENTS),), np.bool_),  # unlocked in that episode so far
    "inventory": ((len(INVENTORY),), np.int32),  # after the step (before any auto-reset)
}

_TRAJ_INFO = ("episode_return", "episode_length", "achievements")


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class CrafterConfig:
    """The Crafter environment (Hafner 2021; crafter 1.8.3 defaults; see the module docstring)."""

    num_envs: int = field(1, doc="Crafter worlds stepped together (one host callback per batched step).", low=1)
    size: int = field(64, doc="Side of the square RGB observation in pixels (crafter's render size).",
                      low=16, high=512)
    area: int = field(64, doc="Side of the square world in cells (Hafner: 64; smaller only for tests).",
                      low=16, high=256)
    view: int = field(9, doc="Side of the local view in cells (9: 7x9 terrain + 2 inventory rows).",
                      low=3, high=31)
    length: int = field(10_000, doc="Step limit of an episode (truncation); Hafner: 10,000.", low=1)
    seed: int = field(0, doc="Seed of the batch (env i's crafter seed is derived from it and i).", low=0)

    def __post_init__(self):
        try:
            validate(self)
        except ConfigError as e:
            raise ConfigError(f"CrafterConfig: {e}") from None


def env_seed(seed: int, index: int) -> int:
    """The 31-bit ``crafter.Env`` seed of env ``index`` in a batch seeded with ``seed``."""
    return int(np.random.SeedSequence(int(seed), spawn_key=(int(index),)).generate_state(1)[0] >> 1)


def key_to_seed(key: jax.Array) -> int:
    """The integer seed :meth:`CrafterEnv.reset` derives from a PRNG key (same rule as Atari's)."""
    return _words_to_seed(np.asarray(jax.device_get(_key_words(key))))


# --------------------------------------------------------------------------------------------------
# Host batch
# --------------------------------------------------------------------------------------------------


class CrafterBatch:
    """``num_envs`` ``crafter.Env`` worlds with auto-reset (host side, numpy).

    ``reset(seed=None)`` returns observations ``(N, size, size, 3)`` uint8; ``step(actions)`` returns
    ``(obs, reward, terminated, truncated, info)``: ``reward`` (N,) float32 is crafter's reward,
    ``terminated`` death, ``truncated`` the step limit, and ``info`` holds the :data:`INFO_SPECS`
    arrays plus ``final_obs``, the observation of each transition *before* any auto-reset. Envs that
    finished are reset in the same call, so ``obs`` is already the first observation of their next
    episode, while ``info`` still describes the finished one (its return, length and achievements).
    """

    def __init__(self, config: CrafterConfig):
        if not isinstance(config, CrafterConfig):
            raise TypeError(f"CrafterBatch: expected a CrafterConfig, got {type(config).__name__}")
        import crafter

        names = tuple(crafter.constants.achievements)
        if names != ACHIEVEMENTS or tuple(crafter.constants.actions) != ACTIONS or tuple(
            crafter.constants.items
        ) != INVENTORY:
            raise RuntimeError(
                "CrafterBatch: the installed crafter package defines other achievements/actions/items than "
                f"crafter 1.8.3 (achievements {names}); install crafter==1.8.3"
            )
        self._crafter = crafter
        self._initial_inventory = np.array([crafter.constants.items[k]["initial"] for k in INVENTORY], np.int32)
        self.config = config
        self.num_envs = n = config.num_envs
        self.num_actions = len(ACTIONS)
        self.action_meanings = list(ACTIONS)
        s = config.size
        self.observation_shape = (s, s, 3)
        self._envs: list[Any] = []
        self.env_seeds: list[int] = []
        self._make_envs(config.seed)
        self._obs = np.zeros((n, s, s, 3), np.uint8)
        self._ep_return = np.zeros((n,), np.float64)
        self._ep_length = np.zeros((n,), np.int64)
        self._unlocked = np.zeros((n, len(ACHIEVEMENTS)), np.bool_)
        self._inventory = np.zeros((n, len(INVENTORY)), np.int32)
        self.last_episode_return = np.full((n,), np.nan, np.float64)
        self._started = False
        #: Counter of reset/step calls; :class:`CrafterEnv` uses it to reject stale states.
        self.tick = 0

    def _make_envs(self, seed: Any) -> None:
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"CrafterBatch.reset: seed must be a non-negative int, got {seed!r}")
        cfg = self.config
        self.env_seeds = [env_seed(int(seed), i) for i in range(self.num_envs)]
        # A fresh crafter.Env per seed (its episode counter restarts at 0); construction is ~50 ms.
        self._envs = [
            self._crafter.Env(area=(cfg.area, cfg.area), view=(cfg.view, cfg.view), size=(cfg.size, cfg.size),
                              reward=True, length=cfg.length, seed=s)
            for s in self.env_seeds
        ]

    def _reset_env(self, i: int) -> np.ndarray:
        obs = self._envs[i].reset()
        self._ep_return[i] = 0.0
        self._ep_length[i] = 0
        self._unlocked[i] = False
        self._inventory[i] = self._initial_inventory
        return obs

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode in every world; ``seed`` re-seeds the batch first (gymnasium-style).

        Without ``seed`` every env simply moves on to its next (differently generated) world.
        Returns the observations ``(N, size, size, 3)`` uint8 (a copy).
        """
        if seed is not None:
            self._make_envs(seed)
        for i in range(self.num_envs):
            self._obs[i] = self._reset_env(i)
        self.last_episode_return[:] = np.nan
        self._started = True
        self.tick += 1
        return self._obs.copy()

    def _check_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(f"CrafterBatch.step: actions must have shape ({self.num_envs},), got {a.shape}")
        if a.dtype.kind not in "iu":
            raise TypeError(f"CrafterBatch.step: actions must be integers, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= self.num_actions):
            raise ValueError(
                f"CrafterBatch.step: actions must lie in [0, {self.num_actions}) ({', '.join(ACTIONS)}), "
                f"got values in [{a.min()}, {a.max()}]"
            )
        return a

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Apply one action per env (ids into :data:`ACTIONS`) and auto-reset finished envs."""
        if not self._started:
            raise RuntimeError("CrafterBatch.step: call reset() before the first step")
        a = self._check_actions(actions)
        n = self.num_envs
        reward = np.zeros((n,), np.float32)
        terminated = np.zeros((n,), np.bool_)
        truncated = np.zeros((n,), np.bool_)
        final_obs = np.empty_like(self._obs)
        info = {k: np.zeros((n, *shape), dt) for k, (shape, dt) in INFO_SPECS.items()}
        for i in range(n):
            obs, r, done, cinfo = self._envs[i].step(int(a[i]))
            dead = cinfo["discount"] == 0.0
            final_obs[i] = obs
            self._ep_return[i] += r
            self._ep_length[i] += 1
            counts = cinfo["achievements"]
            self._unlocked[i] |= np.array([counts[k] > 0 for k in ACHIEVEMENTS], np.bool_)
            self._inventory[i] = [cinfo["inventory"][k] for k in INVENTORY]
            reward[i] = r
            terminated[i] = dead
            truncated[i] = bool(done) and not dead
            info["episode_return"][i] = self._ep_return[i]
            info["episode_length"][i] = self._ep_length[i]
            info["achievements"][i] = self._unlocked[i]
            info["inventory"][i] = self._inventory[i]
            if done:
                self.last_episode_return[i] = self._ep_return[i]
                self._obs[i] = self._reset_env(i)
            else:
                self._obs[i] = obs
        info["final_obs"] = final_obs
        self.tick += 1
        return self._obs.copy(), reward, terminated, truncated, info

    def current_info(self) -> dict[str, np.ndarray]:
        """The running counters in the :data:`INFO_SPECS` layout (of the episodes now in progress)."""
        return {
            "episode_return": self._ep_return.astype(np.float32),
            "episode_length": self._ep_length.astype(np.int32),
            "achievements": self._unlocked.copy(),
            "inventory": self._inventory.copy(),
        }

    _ARRAYS = ("_obs", "_ep_return", "_ep_length", "_unlocked", "_inventory", "last_episode_return")

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue exactly from here, as a picklable dict (see :meth:`restore`)."""
        if not self._started:
            raise RuntimeError("CrafterBatch.snapshot: nothing to save before the first reset()")
        return {
            "config": to_dict(self.config),
            "envs": [pickle.dumps(e) for e in self._envs],
            "env_seeds": list(self.env_seeds),
            "arrays": {name: getattr(self, name).copy() for name in self._ARRAYS},
            "tick": self.tick,
        }

    def restore(self, snap: dict[str, Any]) -> np.ndarray:
        """Restore a :meth:`snapshot` (of a batch with the same config except ``seed``); returns obs."""
        mine = to_dict(self.config)
        theirs = snap.get("config", {})
        for k in mine:
            if k != "seed" and theirs.get(k) != mine[k]:
                raise ValueError(
                    f"CrafterBatch.restore: snapshot config key {k!r} is {theirs.get(k)!r}, this batch has {mine[k]!r}"
                )
        self._envs = [pickle.loads(blob) for blob in snap["envs"]]
        self.env_seeds = list(snap["env_seeds"])
        for name, arr in snap["arrays"].items():
            getattr(self, name)[...] = arr
        self.tick = int(snap["tick"])
        self._started = True
        return self._obs.copy()


# --------------------------------------------------------------------------------------------------
# JAX side
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class CrafterState:
    """What the compiled side knows of the batch after a reset/step (the worlds stay on the host).

    Attributes:
      obs: ``(N, S, S, 3)`` uint8 observation to act on (first frame of a new episode after a reset).
      reward: ``(N,)`` float32 reward of the last step (0 after a reset).
      terminated, truncated: ``(N,)`` bool flags of the last step (death / step limit).
      info: the :data:`INFO_SPECS` arrays and ``final_obs`` (pre-reset observation).
      tick: ``()`` int32, the host call that produced this state; a step from any other is refused.
    """

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict
    tick: jax.Array


class CrafterEnv(HostBatchEnv):
    """JAX interface to a :class:`CrafterBatch`: ``reset(key)`` / ``step(state, actions)`` usable in ``jit``.

    Same API as :class:`~jaxprior.envs.atari.AtariEnv`: every call is one ``io_callback(ordered=True)``
    for the whole batch with fixed result shapes; ``reset(key)`` re-seeds the batch from the key
    (:func:`key_to_seed`); :meth:`collect` runs a compiled ``lax.scan`` rollout and returns an
    :class:`~jaxprior.envs.atari.Trajectory` whose ``info`` holds ``episode_return``,
    ``episode_length`` ``(T, N)`` and ``achievements`` ``(T, N, 22)``.
    """

    discrete = True

    _state_cls = CrafterState
    _traj_info = _TRAJ_INFO
    _hosts = "worlds"

    def __init__(self, config: CrafterConfig | None = None, *, batch: CrafterBatch | None = None):
        if batch is None:
            batch = CrafterBatch(config if config is not None else CrafterConfig())
        elif config is not None and config != batch.config:
            raise ValueError("CrafterEnv: give either config or batch (or a batch built from that config)")
        self.batch = batch
        self.config = batch.config
        self.num_envs = n = batch.num_envs
        self.action_size = batch.num_actions
        self.observation_shape = batch.observation_shape
        obs = jax.ShapeDtypeStruct((n, *self.observation_shape), np.uint8)
        info = {k: jax.ShapeDtypeStruct((n, *shape), dt) for k, (shape, dt) in INFO_SPECS.items()}
        info["final_obs"] = obs
        self._result = {
            "obs": obs,
            "reward": jax.ShapeDtypeStruct((n,), np.float32),
            "terminated": jax.ShapeDtypeStruct((n,), np.bool_),
            "truncated": jax.ShapeDtypeStruct((n,), np.bool_),
            "info": info,
            "tick": jax.ShapeDtypeStruct((), np.int32),
        }
        self._collect_fns: dict[tuple[Callable, int], Callable] = {}


# --------------------------------------------------------------------------------------------------
# The Crafter score (Hafner 2021, Eq. 1)
# --------------------------------------------------------------------------------------------------


def crafter_score(success_rates: jax.Array) -> jax.Array:
    """Crafter score ``S = exp(mean_i ln(1 + s_i)) − 1`` (Hafner 2021, Eq. 1), in percent.

    ``success_rates``: ``(..., 22)`` success rates in percent (``[0, 100]``), in :data:`ACHIEVEMENTS`
    order; the mean runs over the last axis. Pure and jit-able; 0 when nothing is ever unlocked, 100
    when everything always is (computed in float32: ``log1p``/``expm1``, relative error ~1e-6).
    """
    s = jnp.asarray(success_rates, jnp.float32)
    if s.ndim < 1 or s.shape[-1] != len(ACHIEVEMENTS):
        raise ValueError(
            f"crafter_score: success_rates must have a last axis of {len(ACHIEVEMENTS)} achievements, "
            f"got shape {s.shape}"
        )
    return jnp.expm1(jnp.mean(jnp.log1p(s), axis=-1))


def _episode_matrix(episodes: Iterable[Any], where: str) -> np.ndarray:
    """Per-episode unlocked achievements as an ``(E, 22)`` bool matrix (from sets of names or rows)."""
    if isinstance(episodes, (np.ndarray, jax.Array)):
        m = np.asarray(episodes)
        if m.ndim != 2 or m.shape[1] != len(ACHIEVEMENTS):
            raise ValueError(f"{where}: an achievement matrix must have shape (episodes, 22), got {m.shape}")
        return m.astype(np.bool_)
    index = {name: j for j, name in enumerate(ACHIEVEMENTS)}
    rows = []
    for e, ep in enumerate(episodes):
        if isinstance(ep, str):
            raise TypeError(f"{where}: episode {e} is a string {ep!r}; expected a set of achievement names")
        row = np.zeros((len(ACHIEVEMENTS),), np.bool_)
        for name in ep:
            if name not in index:
                raise ValueError(
                    f"{where}: episode {e} names unknown achievement {name!r}; expected one of {', '.join(ACHIEVEMENTS)}"
                )
            row[index[name]] = True
        rows.append(row)
    return np.stack(rows) if rows else np.zeros((0, len(ACHIEVEMENTS)), np.bool_)


def success_rates(episodes: Iterable[Any]) -> np.ndarray:
    """Success rate (percent of episodes) of each achievement, ``(22,)`` float64 in :data:`ACHIEVEMENTS` order.

    ``episodes``: one entry per finished episode, each an iterable of the achievement names unlocked
    in it (e.g. a ``set``), or an ``(E, 22)`` bool matrix (e.g. from :func:`finished_episodes`).
    """
    m = _episode_matrix(episodes, "success_rates")
    if m.shape[0] == 0:
        raise ValueError("success_rates: no episodes given; the success rate of zero episodes is undefined")
    return 100.0 * m.mean(axis=0)


def score_from_episodes(episodes: Iterable[Any]) -> dict[str, Any]:
    """Crafter score of a list of per-episode achievement sets (or an ``(E, 22)`` bool matrix).

    Returns ``{"score": S, "success_rates": {name: percent}, "episodes": E}`` with ``S`` from
    :func:`crafter_score`.
    """
    m = _episode_matrix(episodes, "score_from_episodes")
    rates = success_rates(m)
    return {
        "score": float(crafter_score(rates)),
        "success_rates": {name: float(r) for name, r in zip(ACHIEVEMENTS, rates)},
        "episodes": int(m.shape[0]),
    }


def finished_episodes(done: Any, achievements: Any) -> np.ndarray:
    """Achievement rows ``(E, 22)`` of the episodes that ended in a time-major rollout.

    ``done``: ``(T, N)`` bool (``terminated | truncated`` of a :class:`Trajectory`); ``achievements``:
    ``(T, N, 22)`` (its ``info["achievements"]``, which at an episode's last step is that episode's
    final set). Rows come in time order, then env order.
    """
    d = np.asarray(done, np.bool_)
    a = np.asarray(achievements, np.bool_)
    if a.shape != (*d.shape, len(ACHIEVEMENTS)) or d.ndim != 2:
        raise ValueError(
            f"finished_episodes: expected done (T, N) and achievements (T, N, 22), got {d.shape} and {a.shape}"
        )
    return a[d]


# --------------------------------------------------------------------------------------------------
# Uniform-random baseline
# --------------------------------------------------------------------------------------------------


def random_baseline(
    episodes: int,
    seed: int = 0,
    *,
    length: int = 10_000,
    area: int = 64,
    on_episode: Callable[[int, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Play ``episodes`` Crafter episodes with a uniform-random policy; report returns and the score.

    One :class:`CrafterBatch` env (``CrafterConfig(num_envs=1, seed=seed, length=length, area=area)``)
    and actions from ``numpy.random.default_rng([seed, 1]).integers(17)``, one draw per step, across
    episodes (one env, so no bias towards short episodes from stopping a batch early).

    Returns a JSON-ready dict: ``episodes``, ``seed``, ``length``, ``area``, per-episode lists
    ``returns``, ``lengths``, ``achievements`` (sorted names), ``truncated``; ``mean_return``,
    ``std_return`` (population), ``mean_length``, ``success_rates`` ``{name: percent}``, ``score``,
    ``env_steps``, ``wall_s``.
    """
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise ValueError(f"random_baseline: episodes must be a positive int, got {episodes!r}")
    batch = CrafterBatch(CrafterConfig(num_envs=1, seed=seed, length=length, area=area))
    rng = np.random.default_rng([seed, 1])
    returns: list[float] = []
    lengths: list[int] = []
    unlocked: list[list[str]] = []
    truncated: list[bool] = []
    rows: list[np.ndarray] = []
    env_steps = 0
    start = time.perf_counter()
    batch.reset()
    while len(returns) < episodes:
        _, _, term, trunc, info = batch.step(rng.integers(batch.num_actions, size=(1,)))
        env_steps += 1
        if term[0] or trunc[0]:
            row = info["achievements"][0].copy()
            rows.append(row)
            record = {
                "return": float(info["episode_return"][0]),
                "length": int(info["episode_length"][0]),
                "achievements": [name for name, hit in zip(ACHIEVEMENTS, row) if hit],
                "truncated": bool(trunc[0]),
            }
            returns.append(record["return"])
            lengths.append(record["length"])
            unlocked.append(record["achievements"])
            truncated.append(record["truncated"])
            if on_episode is not None:
                on_episode(len(returns) - 1, record)
    wall = time.perf_counter() - start
    scored = score_from_episodes(np.stack(rows))
    arr = np.asarray(returns, np.float64)
    return {
        "episodes": episodes,
        "seed": seed,
        "length": length,
        "area": area,
        "returns": returns,
        "lengths": lengths,
        "achievements": unlocked,
        "truncated": truncated,
        "mean_return": float(arr.mean()),
        "std_return": float(arr.std()),
        "mean_length": float(np.mean(lengths)),
        "success_rates": scored["success_rates"],
        "score": scored["score"],
        "env_steps": env_steps,
        "wall_s": wall,
    }
