"""On-device replay of real Atari episodes for DART (thesis §3.3; the IRIS data pipeline, Micheli et al. 2023).

DART, like IRIS, keeps every real transition collected so far (100k agent steps in Atari 100k) and trains its
three components on samples of it: the tokenizer on single frames, the world model on segments of
``context_steps`` (20) consecutive steps, and the actor-critic burns its memory in on a context of real frames
before imagining from the last one (thesis §3.3.3, Fig. 3.1).

Layout. Every env of the collection batch owns one *stream* of ``capacity`` slots (a ring): frames
``(N, cap, 64, 64, 3)`` uint8, actions, rewards, ``terminated`` (the episode ended with a real end; a target of
the world model's termination head), ``ends`` (terminated or truncated: the episode boundary) and episode ids.
Every slot also stores the absolute time ``t`` of the step it holds (``-1``: never written), so the step at
absolute time ``t`` lives in slot ``t % cap`` and is still present iff ``time[slot] == t``. A segment never
mixes streams (envs), and a step counts as *valid* for a segment iff it is present and belongs to the same
episode as the segment's reference step (its first step for world-model segments, its last for burn-in
contexts). Invalid steps are returned masked (``mask=False``) — the segment is padded, never stitched across
an episode start — which is the segment convention of IRIS' ``Dataset.sample_batch`` (padding instead of
crossing ``episode`` boundaries).

Everything here is a pure function of a :class:`ReplayState` (a ``flax.struct`` dataclass) and a PRNG key:
jit-able, so the sampling runs inside the compiled training steps. Deviation from IRIS: IRIS samples episodes
first (then a segment inside), which over-weights the steps of short episodes; here segment starts are uniform
over the stored steps (each stored step is equally likely to start a segment).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = ["ReplayState", "Segments", "init", "add", "size", "sample_frames", "sample_segments", "sample_context", "stored_steps"]


@struct.dataclass
class ReplayState:
    """Fixed-capacity replay, one ring per env (see the module docstring). All leaves are arrays.

    frames: (N, cap, H, W, 3) uint8 observation the action of the step was chosen on.
    actions: (N, cap) int32; rewards: (N, cap) float32 (raw); terminated, ends: (N, cap) bool.
    episode: (N, cap) int32 episode id of the step (per stream, increasing).
    time: (N, cap) int32 absolute time of the step in the slot, -1 if empty.
    count: () int32 steps added per stream so far; next_episode: (N,) int32 id of the running episode.
    """

    frames: jax.Array
    actions: jax.Array
    rewards: jax.Array
    terminated: jax.Array
    ends: jax.Array
    episode: jax.Array
    time: jax.Array
    count: jax.Array
    next_episode: jax.Array

    @property
    def num_streams(self) -> int:
        return self.frames.shape[0]

    @property
    def capacity(self) -> int:
        return self.frames.shape[1]


@struct.dataclass
class Segments:
    """Sampled segments, batch-major ``(B, L, ...)``; ``mask`` (B, L) is True on valid steps (see module doc)."""

    frames: jax.Array
    actions: jax.Array
    rewards: jax.Array
    terminated: jax.Array
    mask: jax.Array


def init(num_streams: int, capacity: int, frame_shape: tuple[int, int, int] = (64, 64, 3)) -> ReplayState:
    """An empty replay of ``num_streams`` rings of ``capacity`` steps each."""
    for name, v in (("num_streams", num_streams), ("capacity", capacity)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"replay.init: {name} must be a positive int, got {v!r}")
    n, c = num_streams, capacity
    return ReplayState(
        frames=jnp.zeros((n, c) + tuple(frame_shape), jnp.uint8),
        actions=jnp.zeros((n, c), jnp.int32),
        rewards=jnp.zeros((n, c), jnp.float32),
        terminated=jnp.zeros((n, c), bool),
        ends=jnp.zeros((n, c), bool),
        episode=jnp.full((n, c), -1, jnp.int32),
        time=jnp.full((n, c), -1, jnp.int32),
        count=jnp.zeros((), jnp.int32),
        next_episode=jnp.zeros((n,), jnp.int32),
    )


def size(replay: ReplayState) -> jax.Array:
    """Steps held per stream, ``min(count, capacity)``."""
    return jnp.minimum(replay.count, replay.capacity)


def add(replay: ReplayState, frames, actions, rewards, terminated, truncated) -> ReplayState:
    """Append ``T`` time-major steps of the ``N`` streams: frames (T, N, H, W, 3) uint8, the rest (T, N).

    A step with ``terminated | truncated`` closes its episode: the next step of that stream gets a new id.
    When more than ``capacity`` steps are held, the oldest ones are overwritten.
    """
    frames = jnp.asarray(frames)
    t, n = frames.shape[:2]
    want = (t, n) + replay.frames.shape[2:]
    if tuple(frames.shape) != want or frames.dtype != jnp.uint8:
        raise ValueError(f"replay.add: frames must be uint8 of shape {want} (T, N, H, W, C), got {frames.dtype} "
                         f"{tuple(frames.shape)}")
    if n != replay.num_streams:
        raise ValueError(f"replay.add: expected N={replay.num_streams} streams, got {n}")
    if t > replay.capacity:
        raise ValueError(f"replay.add: at most capacity={replay.capacity} steps per call, got T={t}")
    for name, x in (("actions", actions), ("rewards", rewards), ("terminated", terminated), ("truncated", truncated)):
        if tuple(jnp.shape(x)) != (t, n):
            raise ValueError(f"replay.add: {name} must have shape {(t, n)} (T, N), got {tuple(jnp.shape(x))}")
    terminated = jnp.asarray(terminated, bool)
    ends = terminated | jnp.asarray(truncated, bool)
    # episode id of step t = running id + number of ends strictly before t.
    before = jnp.cumsum(ends.astype(jnp.int32), axis=0) - ends.astype(jnp.int32)
    episode = replay.next_episode[None, :] + before
    abs_time = replay.count + jnp.arange(t, dtype=jnp.int32)
    slots = abs_time % replay.capacity

    def put(buf, x):  # buf (N, cap, ...), x (T, N, ...)
        return buf.at[:, slots].set(jnp.swapaxes(x, 0, 1).astype(buf.dtype))

    return replay.replace(
        frames=put(replay.frames, frames),
        actions=put(replay.actions, jnp.asarray(actions)),
        rewards=put(replay.rewards, jnp.asarray(rewards)),
        terminated=put(replay.terminated, terminated),
        ends=put(replay.ends, ends),
        episode=put(replay.episode, episode),
        time=put(replay.time, jnp.broadcast_to(abs_time[:, None], (t, n))),
        count=replay.count + t,
        next_episode=replay.next_episode + jnp.sum(ends.astype(jnp.int32), axis=0),
    )


def _random_steps(replay: ReplayState, key: jax.Array, batch: int) -> tuple[jax.Array, jax.Array]:
    """``batch`` (stream, absolute time) pairs drawn uniformly over the stored steps."""
    k_s, k_t = jax.random.split(key)
    stream = jax.random.randint(k_s, (batch,), 0, replay.num_streams)
    held = jnp.maximum(size(replay), 1)
    oldest = replay.count - held
    t = oldest + jax.random.randint(k_t, (batch,), 0, held)
    return stream, t.astype(jnp.int32)


def _gather(replay: ReplayState, stream, times, ref_time, tokens=None) -> Segments:
    """Steps at absolute ``times`` (B, L) of ``stream`` (B,), valid where present and in ``ref_time``'s episode.
    With ``tokens`` (an (N, cap, ...) array aligned with the slots) its rows are returned as ``frames``."""
    cap = replay.capacity
    slots = jnp.mod(times, cap)
    s = stream[:, None]
    ref_slot = jnp.mod(ref_time, cap)
    ref_episode = replay.episode[stream, ref_slot]
    present = (replay.time[s, slots] == times) & (times >= 0)
    mask = present & (replay.episode[s, slots] == ref_episode[:, None]) & (replay.time[stream, ref_slot] >= 0)[:, None]
    payload = replay.frames if tokens is None else tokens
    return Segments(
        frames=payload[s, slots],
        actions=jnp.where(mask, replay.actions[s, slots], 0),
        rewards=jnp.where(mask, replay.rewards[s, slots], 0.0),
        terminated=mask & replay.terminated[s, slots],
        mask=mask,
    )


def sample_frames(replay: ReplayState, key: jax.Array, batch: int) -> jax.Array:
    """``batch`` frames (B, H, W, 3) uint8 drawn uniformly from the stored steps (tokenizer batches)."""
    stream, t = _random_steps(replay, key, batch)
    return replay.frames[stream, jnp.mod(t, replay.capacity)]


def _check_tokens(where: str, replay: ReplayState, tokens) -> None:
    if tokens is not None and tuple(tokens.shape[:2]) != tuple(replay.frames.shape[:2]):
        raise ValueError(f"replay.{where}: tokens must be aligned with the replay's slots, shape "
                         f"{tuple(replay.frames.shape[:2])} + (K,) (streams, capacity, tokens per frame), got "
                         f"{tuple(tokens.shape)}")


def sample_segments(replay: ReplayState, key: jax.Array, batch: int, length: int, tokens=None) -> Segments:
    """``batch`` segments of ``length`` steps starting at uniformly drawn stored steps (world-model batches).

    Steps after the end of the start step's episode, or not yet collected, are masked (padding after the valid
    steps, as :func:`jaxprior.dart.world_model.loss` expects). With ``tokens`` (N, cap, K), a per-slot token
    cache (:meth:`jaxprior.dart.agent.DartAgent.encode_replay`), ``frames`` holds the steps' tokens instead.
    """
    _check_tokens("sample_segments", replay, tokens)
    stream, t0 = _random_steps(replay, key, batch)
    times = t0[:, None] + jnp.arange(length, dtype=jnp.int32)[None, :]
    return _gather(replay, stream, times, t0, tokens)


def sample_context(replay: ReplayState, key: jax.Array, batch: int, length: int, tokens=None) -> Segments:
    """``batch`` contexts of ``length`` steps *ending* at uniformly drawn stored steps (actor-critic burn-in).

    The last step is always valid; earlier steps of another episode (before its start) or already overwritten
    are masked, so a burn-in restarts its memory at the episode start. ``tokens``: as for :func:`sample_segments`.
    """
    _check_tokens("sample_context", replay, tokens)
    stream, t_end = _random_steps(replay, key, batch)
    times = t_end[:, None] - jnp.arange(length - 1, -1, -1, dtype=jnp.int32)[None, :]
    return _gather(replay, stream, times, t_end, tokens)


def stored_steps(replay: ReplayState, stream: int, last: int) -> dict[str, Any]:
    """The ``last`` most recent steps of one stream in time order, as numpy arrays (host use: analysis, tests)."""
    count = int(replay.count)
    n = min(last, count, replay.capacity)
    slots = np.arange(count - n, count) % replay.capacity
    return {name: np.asarray(getattr(replay, name)[stream])[slots] for name in ("frames", "actions", "episode", "ends")}
