"""Atari 100k through ale-py: a host-side batch of emulators and a compiled collection loop (thesis ch. 3).

DART (thesis §3.4) is evaluated on the Atari 100k benchmark of Kaiser et al. (2020): 26 games of the
Arcade Learning Environment (Bellemare et al. 2013), 64×64 RGB observations, frame-skip 4, and
100k agent steps (400k frames) of interaction. DART builds on the IRIS code base (Micheli et al. 2023),
whose Atari wrappers (``src/envs/wrappers.py`` there, themselves after OpenAI baselines) define the
protocol reproduced here, equivalent to gym's ``{Game}NoFrameskip-v4``:

* **no sticky actions** (``repeat_action_probability=0``) and the **minimal action set** of the game;
* **frame-skip 4**: an agent action is repeated for 4 emulator frames, rewards are summed (raw, not
  clipped; the world model later learns ``sign(r)``);
* **max-pool** of the last two frames of the skip (removes the flicker of sprites drawn on alternate
  frames) and a **bilinear resize to 64×64 RGB**;
* **no-op starts**: after every game reset, 1..``noop_max`` (30) single-frame NOOPs drawn uniformly;
* **life loss is terminal in training** — the "episodic life" trick of DQN (Mnih et al. 2015), used by
  IRIS: the training episode ends with ``terminated=True`` when a life is lost, but the game is *not*
  reset; the next episode starts after one NOOP agent step from where the game stands. Only a real
  game over (or the frame cap) resets the emulator. Machado et al. (2018, "Revisiting the ALE")
  argue against using life information for *evaluation*, and test mode follows them: no life-loss
  termination, episodes end at game over or at the ``max_frames`` = 108,000-frame cap (30 minutes of
  play), counted from the game reset, no-op frames included.

Two layers, on the generic host-emulator base of :mod:`jaxprior.envs.host_emulator` (auto-reset,
seeding, action checks, snapshots, the ``io_callback`` wrapper); this module supplies the one-emulator
reset and step:

:class:`AtariBatch`
    ``num_envs`` ``ale_py.ALEInterface`` instances stepped in turn on the host (numpy in, numpy out),
    with auto-reset, one env after the other in the calling thread. Host work per agent step is 4
    frames of emulation (~0.05-0.1 ms each on the 2-core CPU) plus one or two PIL resizes (~0.16 ms
    each; one when the two pooled frames are equal): about 1 ms per env-step.

:class:`AtariEnv`
    The JAX-side view (a :class:`~jaxprior.envs.host_emulator.HostBatchEnv`): ``reset(key)`` /
    ``step(state, actions)`` call the host batch through one ordered ``io_callback`` per batched step,
    so a rollout of ``T`` steps of ``N`` envs is one compiled ``lax.scan`` (:meth:`AtariEnv.collect`).
    The emulators live on the host, outside JAX: the env is not vmappable and a state cannot be
    stepped twice.

Games: :class:`AtariConfig` takes any ALE game name whose ROM ships with ale-py (:func:`ale_games`).
The list of the 26 games of the Atari 100k benchmark lives once, next to their reference scores, in
:data:`jaxprior.eval.atari_scores.GAMES`: environments import only ``jaxprior.core`` and the evaluation
package imports nothing outside itself, so the environment does not need the list, and the chapters
that run the benchmark (DART's config, :mod:`jaxprior.dart.random_baseline`) restrict their ``game``
to it.

Checkpoints: :meth:`AtariBatch.snapshot` / :meth:`AtariBatch.restore` save and restore the complete
host state (every emulator through ``ALEInterface.cloneState(include_rng=True)`` /
``restoreState``, the no-op RNGs, the frame buffers and episode counters), as a picklable dict; a
restored batch continues bit-identically. Saving the replay alone (IRIS' choice) also works: then a
resumed run simply starts new episodes.

Deviations from IRIS, and why:

* **Order of max-pool and resize.** IRIS resizes every frame first and max-pools the two *resized*
  frames (its ``ResizeObsWrapper`` sits inside ``MaxAndSkipEnv``); DQN and gymnasium's
  ``AtariPreprocessing`` max-pool the raw 210×160 frames, then resize. ``pool_resized=True`` (default)
  is IRIS' order, ``False`` the DQN order.
* **Resizer.** Always PIL's bilinear filter (what IRIS uses), never OpenCV even when it is installed:
  ``cv2.INTER_LINEAR`` does not widen its kernel when shrinking and gives different pixels, so the
  observations would depend on what happens to be installed.
* **Early game over inside the skip.** IRIS' ``MaxAndSkipEnv`` then pools stale buffer slots; here the
  pool covers the last two frames actually emulated (the previous step's last frame if the game ended
  on the first frame of the skip).
* **Frame cap.** Checked after every frame (like IRIS' ``TimeLimit``, which sits below the frame skip);
  it applies in both modes (IRIS trains with a 20,000-frame cap: set ``max_frames=20_000`` to match).
  IRIS' *test* env uses ``noop_max=1``; ours keeps the configured ``noop_max`` (the protocol of the
  design notes: up to 30 no-op starts in test too).
* The reward of the NOOP step that follows a life loss belongs to no training episode (IRIS drops it
  too); it is counted in ``game_return``, which is the true game score.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from flax import struct

from jaxprior.core.config import ConfigError, field, validate
from jaxprior.envs.host_emulator import HostBatch, HostBatchEnv, HostBatchState, Trajectory, key_to_seed

__all__ = [
    "AtariConfig",
    "AtariBatch",
    "AtariEnv",
    "AtariState",
    "INFO_SPECS",
    "Trajectory",
    "ale_games",
    "rom_path",
    "resize_bilinear",
    "key_to_seed",
]

#: Keys of the per-step ``info`` dict of :class:`AtariBatch` / :class:`AtariEnv`: (trailing shape, dtype).
INFO_SPECS = {
    "lives": ((), np.int32),  # lives left after the step (0 for games without lives)
    "game_over": ((), np.bool_),  # the emulator reached a real game over on this step
    "episode_return": ((), np.float32),  # return of the (training) episode up to and including this step
    "episode_length": ((), np.int32),  # agent steps of that episode, this one included
    "game_return": ((), np.float32),  # score of the game since its last real reset (all lives)
    "game_length": ((), np.int32),  # agent steps since that reset
    "game_frames": ((), np.int32),  # emulator frames since that reset, no-op frames included
}

#: The ``info`` keys a collected :class:`Trajectory` of an :class:`AtariEnv` keeps.
TRAJ_INFO = ("lives", "game_over", "episode_return", "episode_length")


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@functools.cache
def _rom_ids() -> dict[str, str]:
    """ALE game name -> ale-py ROM id of every bundled ROM (``MsPacman`` -> ``ms_pacman``)."""
    from ale_py import roms

    return {"".join(w.capitalize() for w in rom.split("_")): rom for rom in roms.get_all_rom_ids()}


def ale_games() -> tuple[str, ...]:
    """Every ALE game name :class:`AtariConfig` accepts: the games whose ROM ships with ale-py."""
    return tuple(_rom_ids())


@dataclasses.dataclass(frozen=True)
class AtariConfig:
    """The Atari 100k environment protocol (thesis §3.4; IRIS' ``make_atari``; see the module docstring).

    The defaults are the *training* setting; :meth:`test_mode` gives the evaluation setting.
    """

    game: str = field("Pong", doc="ALE game name with a ROM bundled in ale-py (e.g. Pong, MsPacman; the 26 "
                                  "Atari 100k games are jaxprior.eval.atari_scores.GAMES).")
    num_envs: int = field(1, doc="Emulators stepped together (one host callback per batched step).", low=1)
    frame_skip: int = field(4, doc="Emulator frames per agent action; rewards are summed over them.", low=1)
    max_pool: bool = field(True, doc="Observation = pixel-wise max of the last 2 frames of the skip (flicker).")
    pool_resized: bool = field(True, doc="Max-pool the two frames after resizing them (IRIS order); "
                                         "False: pool the raw frames, then resize (DQN order).")
    size: int = field(64, doc="Side of the square RGB observation (PIL bilinear resize of 210x160).",
                      low=8, high=512)
    noop_max: int = field(30, doc="After each game reset, 1..noop_max single-frame NOOPs (0: none).", low=0)
    terminal_on_life_loss: bool = field(True, doc="A lost life ends the episode without resetting the game "
                                                  "(training); False in test mode.")
    max_frames: int = field(108_000, doc="Frame cap of a game (truncation), counted from its reset, "
                                         "no-op frames included; 108k = 30 min of play.", low=1)
    repeat_action_probability: float = field(0.0, doc="Sticky-action probability (Atari 100k: 0).",
                                             low=0.0, high=1.0)
    full_action_space: bool = field(False, doc="Use all 18 ALE actions instead of the game's minimal set.")
    seed: int = field(0, doc="Seed of the host batch (no-op counts; the ALE seed for sticky actions).", low=0)

    def __post_init__(self):
        try:
            validate(self)
        except ConfigError as e:
            raise ConfigError(f"AtariConfig: {e}") from None
        if self.game not in _rom_ids():
            games = ale_games()
            close = difflib.get_close_matches(self.game, games, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ConfigError(f"AtariConfig: game={self.game!r} is not an ALE game with a bundled ROM, one of "
                              f"{', '.join(map(repr, games))}{hint}")

    def test_mode(self, max_frames: int = 108_000) -> AtariConfig:
        """The evaluation protocol: no life-loss termination and a ``max_frames`` cap (108k frames)."""
        return dataclasses.replace(self, terminal_on_life_loss=False, max_frames=max_frames)


def rom_path(game: str) -> Path:
    """Path of the bundled ROM of an ALE game name (``MsPacman`` -> ``.../roms/ms_pacman.bin``)."""
    from ale_py import roms

    rom = _rom_ids().get(game)
    if rom is None:
        raise ValueError(f"rom_path: unknown game {game!r}; expected one of {', '.join(ale_games())}")
    return Path(roms.get_rom_path(rom))


def resize_bilinear(frame: np.ndarray, size: int) -> np.ndarray:
    """PIL bilinear resize of an ``(H, W, 3)`` uint8 frame to ``(size, size, 3)`` (IRIS' resizer)."""
    from PIL import Image

    return np.asarray(Image.fromarray(frame).resize((size, size), Image.Resampling.BILINEAR))


# --------------------------------------------------------------------------------------------------
# Host batch
# --------------------------------------------------------------------------------------------------


class AtariBatch(HostBatch):
    """``num_envs`` ALE emulators with the Atari 100k preprocessing and auto-reset (host side, numpy).

    ``reset()`` returns observations ``(N, size, size, 3)`` uint8; ``step(actions)`` returns
    ``(obs, reward, terminated, truncated, info)`` where ``reward`` is the raw summed reward (float32),
    ``terminated`` marks a game over (or, with ``terminal_on_life_loss``, a lost life), ``truncated``
    the frame cap, and ``info`` holds the :data:`INFO_SPECS` arrays plus ``final_obs``: the last
    observation of each env's transition *before* any auto-reset. Envs that finished are reset in the
    same call, so ``obs`` is already the first observation of their next episode; for them
    ``info["episode_return"]`` is the finished episode's return (also kept in ``last_episode_return``).
    A lost life in training continues the same game (:meth:`continue_world`).

    Seeding: env ``i`` draws its no-op counts from ``numpy.random.default_rng`` on the first child of
    ``SeedSequence(seed, spawn_key=(i,))`` and seeds its ALE from the second child. Without sticky
    actions the emulation itself is deterministic (checked: the ALE seed then changes nothing), so the
    no-op starts are the only randomness of the environment.

    Snapshots (:meth:`snapshot` / :meth:`restore`) hold every emulator through
    ``ALEInterface.cloneState(include_rng=True)``, the no-op RNGs, the frame buffers and the counters.
    """

    info_specs = INFO_SPECS
    snapshot_arrays = ("_raw", "_slot", "_lives", "_game_return", "_game_length")

    def __init__(self, config: AtariConfig):
        if not isinstance(config, AtariConfig):
            raise TypeError(f"AtariBatch: expected an AtariConfig, got {type(config).__name__}")
        import ale_py

        self._rom = str(rom_path(config.game))
        ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
        self._ales = []
        for _ in range(config.num_envs):
            ale = ale_py.ALEInterface()
            ale.setFloat("repeat_action_probability", float(config.repeat_action_probability))
            ale.setInt("frame_skip", 1)  # we skip frames ourselves, to pool the last two
            self._ales.append(ale)
        self._rngs: list[np.random.Generator] = []
        s = config.size
        super().__init__(config, config.num_envs, (s, s, 3))
        ale0 = self._ales[0]
        actions = ale0.getLegalActionSet() if config.full_action_space else ale0.getMinimalActionSet()
        self.action_set = list(actions)
        self.num_actions = len(self.action_set)
        self.action_meanings = [a.name for a in self.action_set]
        self._noop = ale_py.Action.NOOP
        h, w = ale0.getScreenDims()
        n = self.num_envs
        self._raw = np.zeros((n, 2, h, w, 3), np.uint8)  # ring of the last two raw frames per env
        self._slot = np.zeros((n,), np.int64)  # ring slot of the newest frame
        self._lives = np.zeros((n,), np.int64)
        self._game_return = np.zeros((n,), np.float64)
        self._game_length = np.zeros((n,), np.int64)

    # ---------------------------------------------------------------- one emulator

    def seed_worlds(self, seed: int, *, first: bool) -> None:
        """Seed every env's no-op RNG (and its ALE, loading the ROM, when that matters)."""
        self._rngs = []
        for i, ale in enumerate(self._ales):
            np_ss, ale_ss = np.random.SeedSequence(seed, spawn_key=(i,)).spawn(2)
            self._rngs.append(np.random.default_rng(np_ss))
            # Without sticky actions the ALE's RNG is unused, so the (90 ms) ROM reload is skipped.
            if first or self.config.repeat_action_probability > 0:
                ale.setInt("random_seed", int(ale_ss.generate_state(1)[0] >> 1))
                ale.loadROM(self._rom)

    def reset_world(self, i: int) -> np.ndarray:
        """Real reset of env ``i`` with a random number of no-op frames; returns its observation."""
        ale = self._ales[i]
        ale.reset_game()
        noops = int(self._rngs[i].integers(1, self.config.noop_max + 1)) if self.config.noop_max > 0 else 0
        for _ in range(noops):
            ale.act(self._noop)
            if ale.game_over(with_truncation=False):
                ale.reset_game()
        ale.getScreenRGB(self._raw[i, 0])
        self._raw[i, 1] = self._raw[i, 0]
        self._lives[i] = ale.lives()
        self._game_return[i] = self._game_length[i] = 0
        # Like IRIS' NoopResetEnv: the first observation is the last no-op frame, not a pooled pair.
        return resize_bilinear(self._raw[i, 0], self.config.size)

    def _advance(self, i: int, action) -> tuple[float, bool, bool]:
        """Repeat ``action`` for ``frame_skip`` frames; returns (reward, game over, frame cap hit)."""
        ale, raw, cap = self._ales[i], self._raw[i], self.config.max_frames
        reward = 0.0
        for _ in range(self.config.frame_skip):
            reward += ale.act(action)
            self._slot[i] ^= 1
            ale.getScreenRGB(raw[self._slot[i]])
            if ale.game_over(with_truncation=False):
                return reward, True, False
            if ale.getEpisodeFrameNumber() >= cap:
                return reward, False, True
        return reward, False, False

    def _pooled(self, i: int) -> np.ndarray:
        raw, s = self._raw[i], self.config.size
        newest = raw[self._slot[i]]
        if not self.config.max_pool:
            return resize_bilinear(newest, s)
        older = raw[self._slot[i] ^ 1]
        if np.array_equal(newest, older):  # common (static screens): one resize instead of two
            return resize_bilinear(newest, s)
        if self.config.pool_resized:
            return np.maximum(resize_bilinear(newest, s), resize_bilinear(older, s))
        return resize_bilinear(np.maximum(newest, older), s)

    def step_world(self, i: int, action: int) -> tuple[np.ndarray, float, bool, bool, bool, dict[str, Any]]:
        """One agent step (``frame_skip`` frames) of env ``i``; a game over or the frame cap resets it."""
        ale = self._ales[i]
        r, over, capped = self._advance(i, self.action_set[action])
        obs = self._pooled(i)
        lives = ale.lives()
        # lives > 0: some games (Qbert) sit at 0 lives for a few frames before the game over.
        life_lost = bool(lives < self._lives[i] and lives > 0)
        self._lives[i] = lives
        term = over or (self.config.terminal_on_life_loss and life_lost)
        trunc = capped and not term
        self._game_return[i] += r
        self._game_length[i] += 1
        info = {
            "lives": lives,
            "game_over": over,
            "game_return": self._game_return[i],
            "game_length": self._game_length[i],
            "game_frames": ale.getEpisodeFrameNumber(),
        }
        return obs, r, term, trunc, over or capped, info

    def continue_world(self, i: int) -> np.ndarray:
        """Start the next training episode after a lost life: one NOOP agent step, no game reset."""
        reward, over, capped = self._advance(i, self._noop)
        self._game_return[i] += reward
        self._game_length[i] += 1
        self._lives[i] = self._ales[i].lives()
        if over or capped:  # the game ended during that NOOP step: start a new game instead
            return self.reset_world(i)
        return self._pooled(i)

    def describe_actions(self) -> str:
        """The game and its action meanings, for the error message of a bad action."""
        return f"for {self.config.game} ({', '.join(self.action_meanings)})"

    # ---------------------------------------------------------------- introspection and checkpoints

    def frame_numbers(self) -> np.ndarray:
        """Emulator frames since each game's last reset (no-op frames included), ``(N,)`` int64."""
        return np.array([ale.getEpisodeFrameNumber() for ale in self._ales], np.int64)

    def current_info(self) -> dict[str, np.ndarray]:
        """The running counters in the :data:`INFO_SPECS` layout (``game_over`` all False)."""
        return {
            "lives": self._lives.astype(np.int32),
            "game_over": np.zeros((self.num_envs,), np.bool_),
            **self.episode_info(),
            "game_return": self._game_return.astype(np.float32),
            "game_length": self._game_length.astype(np.int32),
            "game_frames": self.frame_numbers().astype(np.int32),
        }

    def world_snapshot(self) -> dict[str, Any]:
        """Every emulator (``cloneState(include_rng=True)``, pickled) and the no-op RNG states."""
        return {
            "ale_states": [pickle.dumps(ale.cloneState(include_rng=True)) for ale in self._ales],
            "rng_states": [rng.bit_generator.state for rng in self._rngs],
        }

    def restore_worlds(self, snap: dict[str, Any]) -> None:
        """Restore the emulators and no-op RNGs of a :meth:`snapshot`."""
        for ale, blob in zip(self._ales, snap["ale_states"]):
            ale.restoreState(pickle.loads(blob))
        for rng, st in zip(self._rngs, snap["rng_states"]):
            rng.bit_generator.state = st


# --------------------------------------------------------------------------------------------------
# JAX side
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class AtariState(HostBatchState):
    """What the compiled side knows of an :class:`AtariBatch` after a reset/step (fields of
    :class:`~jaxprior.envs.host_emulator.HostBatchState`; ``info`` holds the :data:`INFO_SPECS` arrays
    and ``final_obs``)."""


class AtariEnv(HostBatchEnv):
    """JAX interface to an :class:`AtariBatch`: ``reset(key)`` / ``step(state, actions)`` usable in ``jit``.

    Every call is one ``io_callback(ordered=True)`` for the whole batch, with fixed result shapes; the
    callback closes over the host batch. ``reset(key)`` re-seeds the batch from the key
    (:func:`key_to_seed`), so a given key gives the same episodes whatever ``config.seed`` is. Not
    vmappable, not replayable from an old state (see :mod:`jaxprior.envs.host_emulator`). A collected
    :class:`Trajectory` keeps the :data:`TRAJ_INFO` entries of ``info``.
    """

    config_cls = AtariConfig
    batch_cls = AtariBatch
    state_cls = AtariState
    traj_info = TRAJ_INFO
    hosts = "emulators"

    def __init__(self, config: AtariConfig | None = None, *, batch: AtariBatch | None = None):
        super().__init__(config, batch=batch)
