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

Two layers:

:class:`AtariBatch`
    ``num_envs`` ``ale_py.ALEInterface`` instances stepped in turn on the host (numpy in, numpy out),
    with auto-reset, one env after the other in the calling thread. Host work per agent step is 4
    frames of emulation (~0.05-0.1 ms each on the 2-core CPU) plus one or two PIL resizes (~0.16 ms
    each; one when the two pooled frames are equal): about 1 ms per env-step.

:class:`AtariEnv`
    The JAX-side view: ``reset(key)`` / ``step(state, actions)`` call the host batch through
    ``jax.experimental.io_callback(..., ordered=True)`` with fixed result shapes — the *whole batch* in
    one callback per step — so a rollout of ``T`` steps of ``N`` envs is one compiled ``lax.scan``
    (:meth:`AtariEnv.collect`). The emulators live on the host, outside JAX: the env is **not
    vmappable** (JAX refuses to batch an ordered effect, and there is one physical emulator per env
    anyway), a state cannot be stepped twice (each state carries a ``tick`` and the host rejects a
    stale one), and ``pure_callback`` is not used because JAX may drop or repeat it.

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
import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.experimental import io_callback

from jaxprior.core.config import ConfigError, field, to_dict, validate

__all__ = [
    "ATARI_100K_GAMES",
    "AtariConfig",
    "AtariBatch",
    "AtariEnv",
    "AtariState",
    "HostBatchEnv",
    "Trajectory",
    "rom_path",
    "resize_bilinear",
    "key_to_seed",
]

#: The 26 games of the Atari 100k benchmark (Kaiser et al. 2020; thesis Table 3.1), ALE names.
ATARI_100K_GAMES = (
    "Alien", "Amidar", "Assault", "Asterix", "BankHeist", "BattleZone", "Boxing", "Breakout",
    "ChopperCommand", "CrazyClimber", "DemonAttack", "Freeway", "Frostbite", "Gopher", "Hero",
    "Jamesbond", "Kangaroo", "Krull", "KungFuMaster", "MsPacman", "Pong", "PrivateEye", "Qbert",
    "RoadRunner", "Seaquest", "UpNDown",
)  # fmt: skip

#: Keys of the per-step ``info`` dict of :class:`AtariBatch` / :class:`AtariEnv`, with their dtypes.
INFO_DTYPES = {
    "lives": np.int32,  # lives left after the step (0 for games without lives)
    "game_over": np.bool_,  # the emulator reached a real game over on this step
    "episode_return": np.float32,  # return of the (training) episode up to and including this step
    "episode_length": np.int32,  # agent steps of that episode, this one included
    "game_return": np.float32,  # score of the game since its last real reset (all lives)
    "game_length": np.int32,  # agent steps since that reset
    "game_frames": np.int32,  # emulator frames since that reset, no-op frames included
}


# --------------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AtariConfig:
    """The Atari 100k environment protocol (thesis §3.4; IRIS' ``make_atari``; see the module docstring).

    The defaults are the *training* setting; :meth:`test_mode` gives the evaluation setting.
    """

    game: str = field("Pong", doc="ALE game name, one of the 26 Atari 100k games (e.g. Pong, MsPacman).",
                      choices=ATARI_100K_GAMES)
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

    def test_mode(self, max_frames: int = 108_000) -> AtariConfig:
        """The evaluation protocol: no life-loss termination and a ``max_frames`` cap (108k frames)."""
        return dataclasses.replace(self, terminal_on_life_loss=False, max_frames=max_frames)


def rom_path(game: str) -> Path:
    """Path of the bundled ROM of an ALE game name (``MsPacman`` -> ``.../roms/ms_pacman.bin``)."""
    from ale_py import roms

    if game not in ATARI_100K_GAMES:
        raise ValueError(f"rom_path: unknown game {game!r}; expected one of {', '.join(ATARI_100K_GAMES)}")
    snake = re.sub(r"(?<!^)(?=[A-Z])", "_", game).lower()  # UpNDown -> up_n_down
    return Path(roms.get_rom_path(snake))


def resize_bilinear(frame: np.ndarray, size: int) -> np.ndarray:
    """PIL bilinear resize of an ``(H, W, 3)`` uint8 frame to ``(size, size, 3)`` (IRIS' resizer)."""
    from PIL import Image

    return np.asarray(Image.fromarray(frame).resize((size, size), Image.Resampling.BILINEAR))


def key_to_seed(key: jax.Array) -> int:
    """The integer seed :meth:`AtariEnv.reset` derives from a PRNG key (raw ``uint32`` or typed)."""
    return _words_to_seed(np.asarray(jax.device_get(_key_words(key))))


def _key_words(key: jax.Array) -> jax.Array:
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    if key.dtype != jnp.uint32:
        raise TypeError(f"expected a PRNG key (typed, or raw uint32 words), got dtype {key.dtype}")
    return key.reshape(-1)


def _words_to_seed(words: np.ndarray) -> int:
    seed = 0
    for w in np.asarray(words, np.uint32).reshape(-1):
        seed = (seed << 32) | int(w)
    return seed


# --------------------------------------------------------------------------------------------------
# Host batch
# --------------------------------------------------------------------------------------------------


class AtariBatch:
    """``num_envs`` ALE emulators with the Atari 100k preprocessing and auto-reset (host side, numpy).

    ``reset()`` returns observations ``(N, size, size, 3)`` uint8; ``step(actions)`` returns
    ``(obs, reward, terminated, truncated, info)`` where ``reward`` is the raw summed reward (float32),
    ``terminated`` marks a game over (or, with ``terminal_on_life_loss``, a lost life), ``truncated``
    the frame cap, and ``info`` holds the :data:`INFO_DTYPES` arrays plus ``final_obs``: the last
    observation of each env's transition *before* any auto-reset. Envs that finished are reset in the
    same call, so ``obs`` is already the first observation of their next episode; for them
    ``info["episode_return"]`` is the finished episode's return (also kept in ``last_episode_return``).

    Seeding: env ``i`` draws its no-op counts from ``numpy.random.default_rng`` on the first child of
    ``SeedSequence(seed, spawn_key=(i,))`` and seeds its ALE from the second child. Without sticky
    actions the emulation itself is deterministic (checked: the ALE seed then changes nothing), so the
    no-op starts are the only randomness of the environment.
    """

    def __init__(self, config: AtariConfig):
        if not isinstance(config, AtariConfig):
            raise TypeError(f"AtariBatch: expected an AtariConfig, got {type(config).__name__}")
        import ale_py

        self.config = config
        self.num_envs = config.num_envs
        self._rom = str(rom_path(config.game))
        ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
        self._ales = []
        for _ in range(self.num_envs):
            ale = ale_py.ALEInterface()
            ale.setFloat("repeat_action_probability", float(config.repeat_action_probability))
            ale.setInt("frame_skip", 1)  # we skip frames ourselves, to pool the last two
            self._ales.append(ale)
        self._rngs: list[np.random.Generator] = []
        self._seed_all(config.seed, load=True)
        ale0 = self._ales[0]
        actions = ale0.getLegalActionSet() if config.full_action_space else ale0.getMinimalActionSet()
        self.action_set = list(actions)
        self.num_actions = len(self.action_set)
        self.action_meanings = [a.name for a in self.action_set]
        self._noop = ale_py.Action.NOOP
        h, w = ale0.getScreenDims()
        n, s = self.num_envs, config.size
        self.observation_shape = (s, s, 3)
        self._raw = np.zeros((n, 2, h, w, 3), np.uint8)  # ring of the last two raw frames per env
        self._slot = np.zeros((n,), np.int64)  # ring slot of the newest frame
        self._obs = np.zeros((n, s, s, 3), np.uint8)
        self._lives = np.zeros((n,), np.int64)
        self._ep_return = np.zeros((n,), np.float64)
        self._ep_length = np.zeros((n,), np.int64)
        self._game_return = np.zeros((n,), np.float64)
        self._game_length = np.zeros((n,), np.int64)
        self.last_episode_return = np.full((n,), np.nan, np.float64)
        self._started = False
        #: Counter of reset/step calls; :class:`AtariEnv` uses it to reject stale states.
        self.tick = 0

    # ---------------------------------------------------------------- seeding and resets

    def _seed_all(self, seed: int, *, load: bool) -> None:
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"AtariBatch.reset: seed must be a non-negative int, got {seed!r}")
        self._rngs = []
        for i, ale in enumerate(self._ales):
            np_ss, ale_ss = np.random.SeedSequence(int(seed), spawn_key=(i,)).spawn(2)
            self._rngs.append(np.random.default_rng(np_ss))
            # Without sticky actions the ALE's RNG is unused, so the (90 ms) ROM reload is skipped.
            if load or self.config.repeat_action_probability > 0:
                ale.setInt("random_seed", int(ale_ss.generate_state(1)[0] >> 1))
                ale.loadROM(self._rom)

    def _reset_game(self, i: int) -> np.ndarray:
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
        self._ep_return[i] = self._ep_length[i] = 0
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

    def _after_life_loss(self, i: int) -> np.ndarray:
        """Start the next training episode after a lost life: one NOOP agent step, no game reset."""
        reward, over, capped = self._advance(i, self._noop)
        self._game_return[i] += reward
        self._game_length[i] += 1
        self._lives[i] = self._ales[i].lives()
        if over or capped:  # the game ended during that NOOP step: start a new game instead
            return self._reset_game(i)
        self._ep_return[i] = self._ep_length[i] = 0
        return self._pooled(i)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Reset every game (with no-op starts); ``seed`` re-seeds all envs first, as gymnasium's reset.

        Returns the observations ``(N, size, size, 3)`` uint8 (a copy).
        """
        if seed is not None:
            self._seed_all(seed, load=False)
        for i in range(self.num_envs):
            self._obs[i] = self._reset_game(i)
        self.last_episode_return[:] = np.nan
        self._started = True
        self.tick += 1
        return self._obs.copy()

    # ---------------------------------------------------------------- stepping

    def _check_actions(self, actions: Any) -> np.ndarray:
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(f"AtariBatch.step: actions must have shape ({self.num_envs},), got {a.shape}")
        if a.dtype.kind not in "iu":
            raise TypeError(f"AtariBatch.step: actions must be integers, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= self.num_actions):
            raise ValueError(
                f"AtariBatch.step: actions must lie in [0, {self.num_actions}) for {self.config.game} "
                f"({', '.join(self.action_meanings)}), got values in [{a.min()}, {a.max()}]"
            )
        return a

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Apply one action per env (indices into ``action_set``) and auto-reset finished envs.

        Returns ``obs (N,S,S,3) uint8, reward (N,) float32, terminated (N,) bool, truncated (N,) bool,
        info`` (see the class docstring).
        """
        if not self._started:
            raise RuntimeError("AtariBatch.step: call reset() before the first step")
        a = self._check_actions(actions)
        n, cfg = self.num_envs, self.config
        reward = np.zeros((n,), np.float32)
        terminated = np.zeros((n,), np.bool_)
        truncated = np.zeros((n,), np.bool_)
        final_obs = np.empty_like(self._obs)
        info = {k: np.zeros((n,), dt) for k, dt in INFO_DTYPES.items()}
        for i in range(n):
            ale = self._ales[i]
            r, over, capped = self._advance(i, self.action_set[int(a[i])])
            final_obs[i] = self._pooled(i)
            lives = ale.lives()
            # lives > 0: some games (Qbert) sit at 0 lives for a few frames before the game over.
            life_lost = bool(lives < self._lives[i] and lives > 0)
            self._lives[i] = lives
            term = over or (cfg.terminal_on_life_loss and life_lost)
            trunc = capped and not term
            self._ep_return[i] += r
            self._ep_length[i] += 1
            self._game_return[i] += r
            self._game_length[i] += 1
            reward[i], terminated[i], truncated[i] = r, term, trunc
            info["lives"][i] = lives
            info["game_over"][i] = over
            info["episode_return"][i] = self._ep_return[i]
            info["episode_length"][i] = self._ep_length[i]
            info["game_return"][i] = self._game_return[i]
            info["game_length"][i] = self._game_length[i]
            info["game_frames"][i] = ale.getEpisodeFrameNumber()
            if term or trunc:
                self.last_episode_return[i] = self._ep_return[i]
                self._obs[i] = self._reset_game(i) if (over or capped) else self._after_life_loss(i)
            else:
                self._obs[i] = final_obs[i]
        info["final_obs"] = final_obs
        self.tick += 1
        return self._obs.copy(), reward, terminated, truncated, info

    # ---------------------------------------------------------------- introspection and checkpoints

    def frame_numbers(self) -> np.ndarray:
        """Emulator frames since each game's last reset (no-op frames included), ``(N,)`` int64."""
        return np.array([ale.getEpisodeFrameNumber() for ale in self._ales], np.int64)

    def current_info(self) -> dict[str, np.ndarray]:
        """The running counters in the :data:`INFO_DTYPES` layout (``game_over`` all False)."""
        return {
            "lives": self._lives.astype(np.int32),
            "game_over": np.zeros((self.num_envs,), np.bool_),
            "episode_return": self._ep_return.astype(np.float32),
            "episode_length": self._ep_length.astype(np.int32),
            "game_return": self._game_return.astype(np.float32),
            "game_length": self._game_length.astype(np.int32),
            "game_frames": self.frame_numbers().astype(np.int32),
        }

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue exactly from here, as a picklable dict (see :meth:`restore`)."""
        if not self._started:
            raise RuntimeError("AtariBatch.snapshot: nothing to save before the first reset()")
        return {
            "config": to_dict(self.config),
            "ale_states": [pickle.dumps(ale.cloneState(include_rng=True)) for ale in self._ales],
            "rng_states": [rng.bit_generator.state for rng in self._rngs],
            "arrays": {
                name: getattr(self, name).copy()
                for name in ("_raw", "_slot", "_obs", "_lives", "_ep_return", "_ep_length", "_game_return",
                             "_game_length", "last_episode_return")
            },
            "tick": self.tick,
        }

    def restore(self, snap: dict[str, Any]) -> np.ndarray:
        """Restore a :meth:`snapshot` (of a batch with the same config except ``seed``); returns obs."""
        mine = to_dict(self.config)
        theirs = snap.get("config", {})
        for k in mine:
            if k != "seed" and theirs.get(k) != mine[k]:
                raise ValueError(
                    f"AtariBatch.restore: snapshot config key {k!r} is {theirs.get(k)!r}, this batch has {mine[k]!r}"
                )
        for ale, blob in zip(self._ales, snap["ale_states"]):
            ale.restoreState(pickle.loads(blob))
        for rng, st in zip(self._rngs, snap["rng_states"]):
            rng.bit_generator.state = st
        for name, arr in snap["arrays"].items():
            getattr(self, name)[...] = arr
        self.tick = int(snap["tick"])
        self._started = True
        return self._obs.copy()


# --------------------------------------------------------------------------------------------------
# JAX side
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class AtariState:
    """What the compiled side knows of the batch after a reset/step (the emulators stay on the host).

    Attributes:
      obs: ``(N, S, S, 3)`` uint8 observation to act on (first frame of a new episode after a reset).
      reward: ``(N,)`` float32 raw reward of the last step (0 after a reset).
      terminated, truncated: ``(N,)`` bool flags of the last step.
      info: the :data:`INFO_DTYPES` ``(N,)`` arrays and ``final_obs`` (pre-reset observation).
      tick: ``()`` int32, the host call that produced this state; a step from any other is refused.
    """

    obs: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict
    tick: jax.Array


@struct.dataclass
class Trajectory:
    """A collected rollout, time-major ``(T, N, ...)``: ``obs[t]`` is what ``action[t]`` was chosen on;
    ``reward/terminated/truncated[t]`` its outcome; ``info`` the small per-step arrays
    (``lives``, ``game_over``, ``episode_return``, ``episode_length``)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict


_TRAJ_INFO = ("lives", "game_over", "episode_return", "episode_length")


class HostBatchEnv:
    """The JAX side of a host batch of environments (Atari here, Crafter in :mod:`jaxprior.envs.crafter`).

    A subclass sets ``batch`` (the host batch: ``reset(seed)``, ``step(actions)``, ``current_info()``,
    ``tick``, ``num_envs``), ``num_envs``, ``_result`` (the fixed result shapes of one callback) and the class
    attributes below; it gets ``reset``/``step`` through one ordered ``io_callback`` each and the compiled
    ``collect`` scan.
    """

    _state_cls: type = None  # the flax dataclass built from one callback result
    _traj_info: tuple = ()  # info keys recorded in a collected Trajectory
    _hosts: str = "environments"  # what lives on the host, for error messages

    # ---------------------------------------------------------------- host callbacks

    def _host_reset(self, words: np.ndarray) -> dict:
        b = self.batch
        obs = b.reset(seed=_words_to_seed(words))
        n = b.num_envs
        info = b.current_info()
        info["final_obs"] = obs
        return {
            "obs": obs,
            "reward": np.zeros((n,), np.float32),
            "terminated": np.zeros((n,), np.bool_),
            "truncated": np.zeros((n,), np.bool_),
            "info": info,
            "tick": np.int32(b.tick),
        }

    def _host_step(self, tick: np.ndarray, actions: np.ndarray) -> dict:
        b = self.batch
        if int(tick) != b.tick:
            raise RuntimeError(
                f"{type(self).__name__}.step: stale state (tick {int(tick)}, the host batch is at tick {b.tick}). "
                f"The {self._hosts} live on the host and advance on every call: pass the state returned by the "
                "latest reset/step; a state cannot be stepped twice, replayed or vmapped"
            )
        obs, reward, terminated, truncated, info = b.step(actions)
        return {
            "obs": obs,
            "reward": reward,
            "terminated": terminated,
            "truncated": truncated,
            "info": info,
            "tick": np.int32(b.tick),
        }

    # ---------------------------------------------------------------- JAX API

    def reset(self, key: jax.Array):
        """Start new episodes everywhere, seeded from ``key``; traceable (one ordered host callback)."""
        out = io_callback(self._host_reset, self._result, _key_words(key), ordered=True)
        return self._state_cls(**out)

    def step(self, state, actions: jax.Array):
        """Step the batch with ``actions`` ``(N,)`` int (indices into the action set); traceable."""
        name = type(self).__name__
        actions = jnp.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"{name}.step: actions must have shape ({self.num_envs},), got {actions.shape}")
        if not jnp.issubdtype(actions.dtype, jnp.integer):
            raise TypeError(f"{name}.step: actions must be integers, got dtype {actions.dtype}")
        out = io_callback(self._host_step, self._result, state.tick, actions.astype(jnp.int32), ordered=True)
        return self._state_cls(**out)

    def _make_collect(self, policy_fn: Callable, steps: int) -> Callable:
        def run(params, key, state):
            def body(carry, _):
                st, k = carry
                k, k_act = jax.random.split(k)
                action = jnp.asarray(policy_fn(params, st.obs, k_act)).astype(jnp.int32)
                nxt = self.step(st, action)
                rec = Trajectory(
                    obs=st.obs,
                    action=action,
                    reward=nxt.reward,
                    terminated=nxt.terminated,
                    truncated=nxt.truncated,
                    info={name: nxt.info[name] for name in self._traj_info},
                )
                return (nxt, k), rec

            (final, _), traj = jax.lax.scan(body, (state, key), None, length=steps)
            return final, traj

        return jax.jit(run)

    def collect(
        self,
        policy_fn: Callable[[Any, jax.Array, jax.Array], jax.Array],
        params: Any,
        key: jax.Array,
        steps: int,
        state=None,
    ) -> tuple[Any, Trajectory]:
        """Run ``steps`` batched steps as one compiled ``lax.scan``; returns ``(final_state, trajectory)``.

        ``policy_fn(params, obs, key) -> actions`` maps ``(N, S, S, 3)`` uint8 observations to ``(N,)``
        integer actions and must be traceable. With ``state=None`` the batch is first reset:
        ``k_reset, key = jax.random.split(key)`` and ``state = reset(k_reset)``; pass the returned
        ``final_state`` back to continue the same episodes (e.g. IRIS' 200 steps per epoch). Each step
        splits ``key, k_act = jax.random.split(key)`` and calls ``policy_fn(params, obs, k_act)``.
        The compiled scan is cached per ``(policy_fn, steps)``.
        """
        if not isinstance(steps, int) or isinstance(steps, bool) or steps < 1:
            raise ValueError(f"{type(self).__name__}.collect: steps must be a positive int, got {steps!r}")
        if state is None:
            k_reset, key = jax.random.split(key)
            state = self.reset(k_reset)
        fn = self._collect_fns.get((policy_fn, steps))
        if fn is None:
            fn = self._collect_fns[(policy_fn, steps)] = self._make_collect(policy_fn, steps)
        return fn(params, key, state)


class AtariEnv(HostBatchEnv):
    """JAX interface to an :class:`AtariBatch`: ``reset(key)`` / ``step(state, actions)`` usable in ``jit``.

    Every call is one ``io_callback(ordered=True)`` for the whole batch, with fixed result shapes; the
    callback closes over the host batch. ``reset(key)`` re-seeds the batch from the key
    (:func:`key_to_seed`), so a given key gives the same episodes whatever ``config.seed`` is. Not
    vmappable, not replayable from an old state (see the module docstring). It is batched already, so
    it is *not* an :class:`~jaxprior.core.env.Env` for :func:`~jaxprior.core.env.vec_step` (which
    vmaps a single-world env); it does its own auto-reset and reports ``truncated`` itself.
    """

    discrete = True

    _state_cls = AtariState
    _traj_info = _TRAJ_INFO
    _hosts = "emulators"

    def __init__(self, config: AtariConfig | None = None, *, batch: AtariBatch | None = None):
        if batch is None:
            batch = AtariBatch(config if config is not None else AtariConfig())
        elif config is not None and config != batch.config:
            raise ValueError("AtariEnv: give either config or batch (or a batch built from that config)")
        self.batch = batch
        self.config = batch.config
        self.num_envs = batch.num_envs
        self.action_size = batch.num_actions
        self.observation_shape = batch.observation_shape
        n, s = self.num_envs, self.config.size
        vec = lambda dt: jax.ShapeDtypeStruct((n,), dt)  # noqa: E731
        info = {k: vec(dt) for k, dt in INFO_DTYPES.items()}
        info["final_obs"] = jax.ShapeDtypeStruct((n, s, s, 3), np.uint8)
        self._result = {
            "obs": jax.ShapeDtypeStruct((n, s, s, 3), np.uint8),
            "reward": vec(np.float32),
            "terminated": vec(np.bool_),
            "truncated": vec(np.bool_),
            "info": info,
            "tick": jax.ShapeDtypeStruct((), np.int32),
        }
        self._collect_fns: dict[tuple[Callable, int], Callable] = {}
