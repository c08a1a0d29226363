"""Host emulators driven from compiled JAX code: the generic part of the Atari and Crafter environments.

Some environments exist only as host programs with internal state — an Arcade Learning Environment
emulator (:mod:`jaxprior.envs.atari`), a ``crafter.Env`` world (:mod:`jaxprior.envs.crafter`). They
cannot be traced or vmapped, so DART (thesis ch. 3) steps them on the host from inside its compiled
collection loop. This module holds everything about that which does not depend on the game:

:class:`HostBatch`
    ``num_envs`` worlds on the host (numpy in, numpy out), stepped one after the other in the calling
    thread, with **auto-reset**, **seeding** (``reset(seed)`` re-seeds every world), **action checks**,
    running episode counters, a ``tick`` counter of calls, and **snapshots** (a picklable dict from
    :meth:`HostBatch.snapshot`; :meth:`HostBatch.restore` continues bit-identically). A subclass
    supplies only its one-world pieces: :meth:`~HostBatch.seed_worlds`, :meth:`~HostBatch.reset_world`,
    :meth:`~HostBatch.step_world` (and :meth:`~HostBatch.continue_world` where an ended episode can go
    on in the same world, like Atari's life loss), :meth:`~HostBatch.current_info` and the world state
    of a snapshot (:meth:`~HostBatch.world_snapshot` / :meth:`~HostBatch.restore_worlds`).

:class:`HostBatchEnv`
    The JAX-side view of a host batch: ``reset(key)`` / ``step(state, actions)`` call the batch through
    ``jax.experimental.io_callback(..., ordered=True)`` with fixed result shapes — the *whole batch* in
    one callback per step — so a rollout of ``T`` steps is one compiled ``lax.scan``
    (:meth:`HostBatchEnv.collect`). The env is **not vmappable** (JAX refuses to batch an ordered
    effect, and there is one physical world per env anyway), a state cannot be stepped twice (each state
    carries the batch's ``tick`` and the host rejects a stale one), and ``pure_callback`` is not used
    because JAX may drop or repeat it. It is batched already, so it is *not* an
    :class:`~jaxprior.core.env.Env` for :func:`~jaxprior.core.env.vec_step` (which vmaps a single-world
    env); it does its own auto-reset and reports ``truncated`` itself.

Seeding rule shared by both: a PRNG key's raw ``uint32`` words, read as one big-endian integer, are the
batch seed (:func:`key_to_seed`), so a given key gives the same episodes whatever the config's seed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.experimental import io_callback

from jaxprior.core.config import to_dict

__all__ = [
    "HostBatch",
    "HostBatchEnv",
    "HostBatchState",
    "Trajectory",
    "key_words",
    "key_to_seed",
    "words_to_seed",
]


# --------------------------------------------------------------------------------------------------
# Seeds from PRNG keys
# --------------------------------------------------------------------------------------------------


def key_words(key: jax.Array) -> jax.Array:
    """The raw ``uint32`` words of a PRNG key (typed or raw), flattened; traceable."""
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    if key.dtype != jnp.uint32:
        raise TypeError(f"expected a PRNG key (typed, or raw uint32 words), got dtype {key.dtype}")
    return key.reshape(-1)


def words_to_seed(words: np.ndarray) -> int:
    """The integer whose base-2**32 digits are ``words``, most significant first (host side)."""
    seed = 0
    for w in np.asarray(words, np.uint32).reshape(-1):
        seed = (seed << 32) | int(w)
    return seed


def key_to_seed(key: jax.Array) -> int:
    """The integer seed :meth:`HostBatchEnv.reset` derives from a PRNG key (raw ``uint32`` or typed)."""
    return words_to_seed(np.asarray(jax.device_get(key_words(key))))


# --------------------------------------------------------------------------------------------------
# Host batch
# --------------------------------------------------------------------------------------------------


class HostBatch:
    """``num_envs`` host worlds with auto-reset, seeding, action checks and snapshots (numpy side).

    ``reset(seed=None)`` returns observations ``(N, *observation_shape)`` uint8; ``step(actions)``
    returns ``(obs, reward, terminated, truncated, info)`` with ``reward`` ``(N,)`` float32,
    ``terminated``/``truncated`` ``(N,)`` bool and ``info`` holding one array per :attr:`info_specs`
    entry plus ``final_obs``: the last observation of each env's transition *before* any auto-reset.
    Envs that finished are restarted in the same call, so ``obs`` is already the first observation of
    their next episode, while ``info`` still describes the finished one (for them
    ``info["episode_return"]`` is the finished episode's return, also kept in ``last_episode_return``).

    A subclass calls ``super().__init__(config, num_envs, observation_shape)`` once it can seed its
    worlds, sets ``num_actions``, ``action_meanings`` and the class attributes :attr:`info_specs` and
    :attr:`snapshot_arrays`, and implements the one-world hooks below.
    """

    #: Per-step ``info`` entries: name -> (trailing shape, dtype); ``episode_return`` and
    #: ``episode_length`` are filled in by :meth:`step`, the others by :meth:`step_world`.
    info_specs: dict[str, tuple[tuple[int, ...], Any]] = {}
    #: Names of the subclass' own array attributes a snapshot saves and restores in place.
    snapshot_arrays: tuple[str, ...] = ()

    def __init__(self, config: Any, num_envs: int, observation_shape: tuple[int, ...]):
        self.config = config
        self.num_envs = n = num_envs
        self.observation_shape = tuple(observation_shape)
        self._obs = np.zeros((n, *self.observation_shape), np.uint8)
        self._ep_return = np.zeros((n,), np.float64)
        self._ep_length = np.zeros((n,), np.int64)
        #: Return of each env's last finished episode (NaN until one finishes after a reset).
        self.last_episode_return = np.full((n,), np.nan, np.float64)
        self._started = False
        #: Counter of reset/step calls; :class:`HostBatchEnv` uses it to reject stale states.
        self.tick = 0
        self.seed_worlds(self.check_seed(config.seed), first=True)

    # ---------------------------------------------------------------- one-world hooks (subclass)

    def seed_worlds(self, seed: int, *, first: bool) -> None:
        """(Re-)seed every world from the batch seed; ``first`` on construction."""
        raise NotImplementedError

    def reset_world(self, i: int) -> np.ndarray:
        """Start a new episode in a fresh world ``i``; returns its first observation."""
        raise NotImplementedError

    def step_world(self, i: int, action: int) -> tuple[np.ndarray, float, bool, bool, bool, dict[str, Any]]:
        """One agent step of world ``i``: ``(obs, reward, terminated, truncated, reset, info)``.

        ``obs`` is the observation after the step; ``reset`` says how an episode that ended here goes
        on (True: :meth:`reset_world`, False: :meth:`continue_world`); ``info`` maps the subclass' own
        :attr:`info_specs` names to world ``i``'s values.
        """
        raise NotImplementedError

    def continue_world(self, i: int) -> np.ndarray:
        """Start the next episode in the same world ``i`` (no reset); returns its first observation."""
        raise NotImplementedError(f"{type(self).__name__}: episodes always end with a world reset")

    def current_info(self) -> dict[str, np.ndarray]:
        """The running counters in the :attr:`info_specs` layout (of the episodes now in progress)."""
        raise NotImplementedError

    def world_snapshot(self) -> dict[str, Any]:
        """The worlds' own state for :meth:`snapshot` (picklable values)."""
        raise NotImplementedError

    def restore_worlds(self, snap: dict[str, Any]) -> None:
        """Restore what :meth:`world_snapshot` saved (``snap`` is the whole snapshot)."""
        raise NotImplementedError

    def describe_actions(self) -> str:
        """What the valid actions are, for the error message of a bad action."""
        return f"({', '.join(self.action_meanings)})"

    # ---------------------------------------------------------------- generic part

    def check_seed(self, seed: Any) -> int:
        """``seed`` as an int, or ``ValueError`` unless it is a non-negative int."""
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"{type(self).__name__}.reset: seed must be a non-negative int, got {seed!r}")
        return int(seed)

    def check_actions(self, actions: Any) -> np.ndarray:
        """``actions`` as an ``(N,)`` integer array in ``[0, num_actions)``, or a ``ValueError``/``TypeError``."""
        name = type(self).__name__
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            raise ValueError(f"{name}.step: actions must have shape ({self.num_envs},), got {a.shape}")
        if a.dtype.kind not in "iu":
            raise TypeError(f"{name}.step: actions must be integers, got dtype {a.dtype}")
        if a.size and (a.min() < 0 or a.max() >= self.num_actions):
            raise ValueError(
                f"{name}.step: actions must lie in [0, {self.num_actions}) {self.describe_actions()}, "
                f"got values in [{a.min()}, {a.max()}]"
            )
        return a

    def episode_info(self) -> dict[str, np.ndarray]:
        """The running ``episode_return`` (float32) and ``episode_length`` (int32) of every env."""
        return {"episode_return": self._ep_return.astype(np.float32),
                "episode_length": self._ep_length.astype(np.int32)}

    def _start_episode(self, i: int, obs: np.ndarray) -> None:
        self._obs[i] = obs
        self._ep_return[i] = 0.0
        self._ep_length[i] = 0

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode in every world; ``seed`` re-seeds all worlds first (gymnasium-style).

        Returns the observations ``(N, *observation_shape)`` uint8 (a copy).
        """
        if seed is not None:
            self.seed_worlds(self.check_seed(seed), first=False)
        for i in range(self.num_envs):
            self._start_episode(i, self.reset_world(i))
        self.last_episode_return[:] = np.nan
        self._started = True
        self.tick += 1
        return self._obs.copy()

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Apply one action per env (indices into the action set) and auto-reset finished envs.

        Returns ``obs, reward (N,) float32, terminated (N,) bool, truncated (N,) bool, info`` (see the
        class docstring).
        """
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.step: call reset() before the first step")
        a = self.check_actions(actions)
        n = self.num_envs
        reward = np.zeros((n,), np.float32)
        terminated = np.zeros((n,), np.bool_)
        truncated = np.zeros((n,), np.bool_)
        final_obs = np.empty_like(self._obs)
        info = {k: np.zeros((n, *shape), dt) for k, (shape, dt) in self.info_specs.items()}
        for i in range(n):
            obs, r, term, trunc, reset, world_info = self.step_world(i, int(a[i]))
            final_obs[i] = obs
            self._ep_return[i] += r
            self._ep_length[i] += 1
            reward[i], terminated[i], truncated[i] = r, term, trunc
            info["episode_return"][i] = self._ep_return[i]
            info["episode_length"][i] = self._ep_length[i]
            for k, v in world_info.items():
                info[k][i] = v
            if term or trunc:
                self.last_episode_return[i] = self._ep_return[i]
                self._start_episode(i, self.reset_world(i) if reset else self.continue_world(i))
            else:
                self._obs[i] = obs
        info["final_obs"] = final_obs
        self.tick += 1
        return self._obs.copy(), reward, terminated, truncated, info

    _BASE_ARRAYS = ("_obs", "_ep_return", "_ep_length", "last_episode_return")

    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue exactly from here, as a picklable dict (see :meth:`restore`)."""
        if not self._started:
            raise RuntimeError(f"{type(self).__name__}.snapshot: nothing to save before the first reset()")
        names = self.snapshot_arrays + self._BASE_ARRAYS
        return {
            "config": to_dict(self.config),
            **self.world_snapshot(),
            "arrays": {name: getattr(self, name).copy() for name in names},
            "tick": self.tick,
        }

    def restore(self, snap: dict[str, Any]) -> np.ndarray:
        """Restore a :meth:`snapshot` (of a batch with the same config except ``seed``); returns obs."""
        mine = to_dict(self.config)
        theirs = snap.get("config", {})
        for k in mine:
            if k != "seed" and theirs.get(k) != mine[k]:
                raise ValueError(
                    f"{type(self).__name__}.restore: snapshot config key {k!r} is {theirs.get(k)!r}, "
                    f"this batch has {mine[k]!r}"
                )
        self.restore_worlds(snap)
        for name, arr in snap["arrays"].items():
            getattr(self, name)[...] = arr
        self.tick = int(snap["tick"])
        self._started = True
        return self._obs.copy()


# --------------------------------------------------------------------------------------------------
# JAX side
# --------------------------------------------------------------------------------------------------


@struct.dataclass
class HostBatchState:
    """What the compiled side knows of a host batch after a reset/step (the worlds stay on the host).

    Attributes:
      obs: ``(N, *observation_shape)`` uint8 observation to act on (first frame of a new episode after
        a reset).
      reward: ``(N,)`` float32 reward of the last step (0 after a reset).
      terminated, truncated: ``(N,)`` bool flags of the last step.
      info: the batch's ``info_specs`` arrays and ``final_obs`` (pre-reset observation).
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
    ``reward/terminated/truncated[t]`` its outcome; ``info`` the per-step arrays the env records
    (:attr:`HostBatchEnv.traj_info`)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: dict


class HostBatchEnv:
    """JAX interface to a :class:`HostBatch`: ``reset(key)`` / ``step(state, actions)`` usable in ``jit``.

    Every call is one ``io_callback(ordered=True)`` for the whole batch, with fixed result shapes
    (:attr:`result_shapes`); the callback closes over the host batch. ``reset(key)`` re-seeds the
    batch from the key (:func:`key_to_seed`). Not vmappable, not replayable from an old state (see the
    module docstring). A subclass sets the class attributes ``config_cls``, ``batch_cls``,
    ``state_cls``, ``traj_info`` and ``hosts``.
    """

    discrete = True

    config_cls: type = None  # the config dataclass of the batch
    batch_cls: type = None  # the HostBatch subclass built from that config
    state_cls: type = HostBatchState  # the state dataclass built from one callback result
    traj_info: tuple[str, ...] = ()  # info keys recorded in a collected Trajectory
    hosts: str = "environments"  # what lives on the host, for error messages

    def __init__(self, config: Any = None, *, batch: HostBatch | None = None):
        name = type(self).__name__
        if batch is None:
            batch = self.batch_cls(config if config is not None else self.config_cls())
        elif config is not None and config != batch.config:
            raise ValueError(f"{name}: give either config or batch (or a batch built from that config)")
        self.batch = batch
        self.config = batch.config
        self.num_envs = n = batch.num_envs
        self.action_size = batch.num_actions
        self.observation_shape = batch.observation_shape
        obs = jax.ShapeDtypeStruct((n, *self.observation_shape), np.uint8)
        info = {k: jax.ShapeDtypeStruct((n, *shape), dt) for k, (shape, dt) in batch.info_specs.items()}
        info["final_obs"] = obs
        #: The fixed shapes and dtypes of one host callback's result (a state's fields as a dict).
        self.result_shapes = {
            "obs": obs,
            "reward": jax.ShapeDtypeStruct((n,), np.float32),
            "terminated": jax.ShapeDtypeStruct((n,), np.bool_),
            "truncated": jax.ShapeDtypeStruct((n,), np.bool_),
            "info": info,
            "tick": jax.ShapeDtypeStruct((), np.int32),
        }
        self._collect_fns: dict[tuple[Callable, int], Callable] = {}

    # ---------------------------------------------------------------- host callbacks

    def _host_reset(self, words: np.ndarray) -> dict:
        b = self.batch
        obs = b.reset(seed=words_to_seed(words))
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
                f"The {self.hosts} live on the host and advance on every call: pass the state returned by the "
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
        out = io_callback(self._host_reset, self.result_shapes, key_words(key), ordered=True)
        return self.state_cls(**out)

    def step(self, state, actions: jax.Array):
        """Step the batch with ``actions`` ``(N,)`` int (indices into the action set); traceable."""
        name = type(self).__name__
        actions = jnp.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"{name}.step: actions must have shape ({self.num_envs},), got {actions.shape}")
        if not jnp.issubdtype(actions.dtype, jnp.integer):
            raise TypeError(f"{name}.step: actions must be integers, got dtype {actions.dtype}")
        out = io_callback(self._host_step, self.result_shapes, state.tick, actions.astype(jnp.int32), ordered=True)
        return self.state_cls(**out)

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
                    info={name: nxt.info[name] for name in self.traj_info},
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

        ``policy_fn(params, obs, key) -> actions`` maps ``(N, *observation_shape)`` uint8 observations to
        ``(N,)`` integer actions and must be traceable. With ``state=None`` the batch is first reset:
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
        return self.collect_fn(policy_fn, steps)(params, key, state)

    def collect_fn(self, policy_fn: Callable, steps: int) -> Callable:
        """The compiled rollout :meth:`collect` runs, ``(params, key, state) -> (final_state, trajectory)``.

        Built once per ``(policy_fn, steps)`` and cached; ``key`` is the key of the first step's split
        (no reset happens inside).
        """
        fn = self._collect_fns.get((policy_fn, steps))
        if fn is None:
            fn = self._collect_fns[(policy_fn, steps)] = self._make_collect(policy_fn, steps)
        return fn
