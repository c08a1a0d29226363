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

The **Crafter score** (Hafner 2021, Eq. 1) of the episodes played here, the success rates behind it
and the 22 achievement names are evaluation, in :mod:`jaxprior.eval.crafter_score`; the
uniform-random agent that plays and scores Crafter episodes is
:func:`jaxprior.dart.random_baseline.crafter_random_baseline`. This module needs neither: the
``achievements`` vector of its ``info`` follows the order of the installed crafter package
(``crafter.constants.achievements``, alphabetical in 1.8.3), which is the order of
:data:`jaxprior.eval.crafter_score.ACHIEVEMENTS`.

Two layers, on the generic host-emulator base of :mod:`jaxprior.envs.host_emulator` (auto-reset,
seeding, action checks, snapshots, the ``io_callback`` wrapper), like :mod:`jaxprior.envs.atari` (the
DART trainer can take either); this module supplies the one-world reset and step:

:class:`CrafterBatch`
    ``num_envs`` ``crafter.Env`` instances stepped in turn on the host (numpy in, numpy out) with
    auto-reset. Stepping costs ~1 ms per env-step (rendering); a reset costs ~0.2 s (32×32 world) to
    ~0.8 s (the default 64×64 world) on the 2-core CPU, dominated by crafter's pure-Python world
    generation.

:class:`CrafterEnv`
    The JAX-side view: ``reset(key)`` / ``step(state, actions)`` call the host batch through
    ``jax.experimental.io_callback(..., ordered=True)`` with fixed result shapes — the whole batch in
    one callback per step — so a rollout is one compiled ``lax.scan`` (:meth:`CrafterEnv.collect`, same
    signature and :class:`~jaxprior.envs.host_emulator.Trajectory` type as Atari's). Not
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
  order of the crafter package, the inventory as ``(16,)`` int32 in :data:`INVENTORY` order); the
  semantic map and player position are not passed to JAX.
* The world ``area`` and episode ``length`` are configurable (defaults are crafter's); tests use a small
  world only to keep world generation cheap — results must use the defaults.
"""

from __future__ import annotations

import dataclasses
import pickle
from typing import Any

import numpy as np
from flax import struct

from jaxprior.core.config import ConfigError, field, validate
from jaxprior.envs.host_emulator import HostBatch, HostBatchEnv, HostBatchState, Trajectory, key_to_seed

__all__ = [
    "ACTIONS",
    "INVENTORY",
    "INFO_SPECS",
    "NUM_ACHIEVEMENTS",
    "CrafterConfig",
    "CrafterBatch",
    "CrafterEnv",
    "CrafterState",
    "Trajectory",
    "env_seed",
    "key_to_seed",
]

#: Number of Crafter achievements (Hafner 2021, Fig. 4); the names, in order, are crafter's own.
NUM_ACHIEVEMENTS = 22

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
    "achievements": ((NUM_ACHIEVEMENTS,), np.bool_),  # unlocked in that episode so far (crafter's order)
    "inventory": ((len(INVENTORY),), np.int32),  # after the step (before any auto-reset)
}

#: The ``info`` keys a collected :class:`Trajectory` of a :class:`CrafterEnv` keeps.
TRAJ_INFO = ("episode_return", "episode_length", "achievements")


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


# --------------------------------------------------------------------------------------------------
# Host batch
# --------------------------------------------------------------------------------------------------


class CrafterBatch(HostBatch):
    """``num_envs`` ``crafter.Env`` worlds with auto-reset (host side, numpy).

    ``reset(seed=None)`` returns observations ``(N, size, size, 3)`` uint8; ``step(actions)`` returns
    ``(obs, reward, terminated, truncated, info)``: ``reward`` (N,) float32 is crafter's reward,
    ``terminated`` death, ``truncated`` the step limit, and ``info`` holds the :data:`INFO_SPECS`
    arrays plus ``final_obs``, the observation of each transition *before* any auto-reset. Envs that
    finished are reset in the same call, so ``obs`` is already the first observation of their next
    episode, while ``info`` still describes the finished one (its return, length and achievements).
    :attr:`achievements` names the entries of ``info["achievements"]``.
    """

    info_specs = INFO_SPECS
    snapshot_arrays = ("_unlocked", "_inventory")

    def __init__(self, config: CrafterConfig):
        if not isinstance(config, CrafterConfig):
            raise TypeError(f"CrafterBatch: expected a CrafterConfig, got {type(config).__name__}")
        import crafter

        names = tuple(crafter.constants.achievements)
        if len(names) != NUM_ACHIEVEMENTS or tuple(crafter.constants.actions) != ACTIONS or tuple(
            crafter.constants.items
        ) != INVENTORY:
            raise RuntimeError(
                "CrafterBatch: the installed crafter package defines other achievements/actions/items than "
                f"crafter 1.8.3 (achievements {names}); install crafter==1.8.3"
            )
        #: Names of the ``info["achievements"]`` entries, in order (the crafter package's).
        self.achievements: tuple[str, ...] = names
        self._crafter = crafter
        self._initial_inventory = np.array([crafter.constants.items[k]["initial"] for k in INVENTORY], np.int32)
        self._envs: list[Any] = []
        self.env_seeds: list[int] = []
        s = config.size
        super().__init__(config, config.num_envs, (s, s, 3))
        self.num_actions = len(ACTIONS)
        self.action_meanings = list(ACTIONS)
        n = self.num_envs
        self._unlocked = np.zeros((n, NUM_ACHIEVEMENTS), np.bool_)
        self._inventory = np.zeros((n, len(INVENTORY)), np.int32)

    def seed_worlds(self, seed: int, *, first: bool) -> None:
        """A fresh ``crafter.Env`` per env with seed :func:`env_seed` (its episode counter restarts at 0)."""
        cfg = self.config
        self.env_seeds = [env_seed(seed, i) for i in range(self.num_envs)]
        # Construction is ~50 ms per world.
        self._envs = [
            self._crafter.Env(area=(cfg.area, cfg.area), view=(cfg.view, cfg.view), size=(cfg.size, cfg.size),
                              reward=True, length=cfg.length, seed=s)
            for s in self.env_seeds
        ]

    def reset_world(self, i: int) -> np.ndarray:
        """Move world ``i`` on to its next (differently generated) world; returns the first observation."""
        obs = self._envs[i].reset()
        self._unlocked[i] = False
        self._inventory[i] = self._initial_inventory
        return obs

    def step_world(self, i: int, action: int) -> tuple[np.ndarray, float, bool, bool, bool, dict[str, Any]]:
        """One step of world ``i``; death terminates, the step limit truncates, both reset the world."""
        obs, r, done, cinfo = self._envs[i].step(action)
        dead = cinfo["discount"] == 0.0
        counts = cinfo["achievements"]
        self._unlocked[i] |= np.array([counts[k] > 0 for k in self.achievements], np.bool_)
        self._inventory[i] = [cinfo["inventory"][k] for k in INVENTORY]
        info = {"achievements": self._unlocked[i], "inventory": self._inventory[i]}
        return obs, r, dead, bool(done) and not dead, True, info

    def current_info(self) -> dict[str, np.ndarray]:
        """The running counters in the :data:`INFO_SPECS` layout (of the episodes now in progress)."""
        return {
            **self.episode_info(),
            "achievements": self._unlocked.copy(),
            "inventory": self._inventory.copy(),
        }

    def world_snapshot(self) -> dict[str, Any]:
        """Every ``crafter.Env`` pickled (world, mobs, RNG, episode counter; ~100 kB each) and the seeds."""
        return {"envs": [pickle.dumps(e) for e in self._envs], "env_seeds": list(self.env_seeds)}

    def restore_worlds(self, snap: dict[str, Any]) -> None:
        """Restore the worlds and their seeds of a :meth:`snapshot`."""
        self._envs = [pickle.loads(blob) for blob in snap["envs"]]
        self.env_seeds = list(snap["env_seeds"])


# --------------------------------------------------------------------------------------------------
# JAX side
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class CrafterState(HostBatchState):
    """What the compiled side knows of a :class:`CrafterBatch` after a reset/step (fields of
    :class:`~jaxprior.envs.host_emulator.HostBatchState`; ``terminated``/``truncated`` are death and the
    step limit, ``info`` holds the :data:`INFO_SPECS` arrays and ``final_obs``)."""


class CrafterEnv(HostBatchEnv):
    """JAX interface to a :class:`CrafterBatch`: ``reset(key)`` / ``step(state, actions)`` usable in ``jit``.

    Same API as :class:`~jaxprior.envs.atari.AtariEnv`: every call is one ``io_callback(ordered=True)``
    for the whole batch with fixed result shapes; ``reset(key)`` re-seeds the batch from the key
    (:func:`key_to_seed`); :meth:`collect` runs a compiled ``lax.scan`` rollout and returns a
    :class:`Trajectory` whose ``info`` holds ``episode_return``, ``episode_length`` ``(T, N)`` and
    ``achievements`` ``(T, N, 22)``.
    """

    config_cls = CrafterConfig
    batch_cls = CrafterBatch
    state_cls = CrafterState
    traj_info = TRAJ_INFO
    hosts = "worlds"

    def __init__(self, config: CrafterConfig | None = None, *, batch: CrafterBatch | None = None):
        super().__init__(config, batch=batch)
