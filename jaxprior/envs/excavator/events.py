"""Infraction counters and the operator score of thesis Table 2.2 (and the extra counter of Table 2.3).

The session score starts at 0 and loses the Table 2.2 penalty for each infraction, floored at -100
(§2.2.3, §2.2.5); sessions scoring above -25 are experts (§2.2.5: 7 of the 40 thesis sessions).
Environment collisions (arm or bucket into the ground) are an input of the safety model (Table 2.3)
but carry no penalty in Table 2.2, so they do not change the score.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

#: Counter names in the order used everywhere (dataset columns, env info, safety inputs).
COUNTERS = (
    "balls_knocked",
    "barrels_knocked",
    "barrels_touched",
    "equipment_collisions",
    "poles_fell",
    "poles_touched",
    "environment_collisions",
)

#: Table 2.2 penalty per infraction (environment collisions: none, see module docstring).
PENALTIES: Mapping[str, float] = {
    "balls_knocked": -2.0,
    "barrels_knocked": -5.0,
    "barrels_touched": -2.0,
    "equipment_collisions": -5.0,
    "poles_fell": -5.0,
    "poles_touched": -2.0,
    "environment_collisions": 0.0,
}

#: The 5 inputs of the safety distribution (Table 2.3, safety column).
SAFETY_INPUTS = ("poles_touched", "poles_fell", "equipment_collisions", "environment_collisions", "balls_knocked")

SCORE_FLOOR = -100.0
EXPERT_THRESHOLD = -25.0


def score(counts: Mapping[str, float]) -> float:
    """Score of a session from its infraction totals (Table 2.2), floored at -100."""
    unknown = set(counts) - set(COUNTERS)
    if unknown:
        raise ValueError(f"score: unknown infraction counter(s) {sorted(unknown)}; expected names from {COUNTERS}")
    raw = sum(PENALTIES[k] * float(v) for k, v in counts.items())
    return max(SCORE_FLOOR, raw)


def penalty_vector() -> np.ndarray:
    """Penalties in :data:`COUNTERS` order (for vectorised scoring inside JAX code)."""
    return np.asarray([PENALTIES[k] for k in COUNTERS], np.float32)


def is_expert(session_score: float) -> bool:
    return session_score > EXPERT_THRESHOLD
