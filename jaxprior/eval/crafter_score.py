"""The Crafter score (Hafner 2021, Eq. 1) and the success rates it aggregates (thesis §3.4.4).

Crafter (Hafner, "Benchmarking the Spectrum of Agent Capabilities", 2021) has 22 achievements
(:data:`ACHIEVEMENTS`). The success rate ``s_i ∈ [0, 100]`` of achievement ``i`` is the percent of
episodes in which it was unlocked at least once, and the **Crafter score** is their geometric mean
offset by one,

    S = exp( (1/N) Σ_i ln(1 + s_i) ) − 1,    N = 22,

so that rare, hard achievements weigh as much as common ones: :func:`crafter_score` is that formula,
:func:`success_rates` / :func:`score_from_episodes` compute it from per-episode achievement sets, and
:func:`finished_episodes` picks those sets out of a time-major rollout. Hafner computes the success
rates over all episodes played during the 1M training steps; which episodes to feed in is the caller's
choice (DART's report scores its test episodes).

The achievement vectors of :class:`jaxprior.envs.crafter.CrafterBatch` follow the installed crafter
package's order (``crafter.constants.achievements``), which for crafter 1.8.3 is :data:`ACHIEVEMENTS`
(checked in ``tests/test_crafter.py``). Like the rest of :mod:`jaxprior.eval`, this module imports
nothing of jaxprior outside the package.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["ACHIEVEMENTS", "crafter_score", "finished_episodes", "score_from_episodes", "success_rates"]

#: The 22 achievements of Crafter (Hafner 2021, Fig. 4), in crafter's own (alphabetical) order.
ACHIEVEMENTS: tuple[str, ...] = (
    "collect_coal", "collect_diamond", "collect_drink", "collect_iron", "collect_sapling",
    "collect_stone", "collect_wood", "defeat_skeleton", "defeat_zombie", "eat_cow", "eat_plant",
    "make_iron_pickaxe", "make_iron_sword", "make_stone_pickaxe", "make_stone_sword",
    "make_wood_pickaxe", "make_wood_sword", "place_furnace", "place_plant", "place_stone",
    "place_table", "wake_up",
)  # fmt: skip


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

    ``done``: ``(T, N)`` bool (``terminated | truncated`` of a collected trajectory); ``achievements``:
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
