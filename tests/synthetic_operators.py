"""Synthetic operators for the chapter-2 tests (no simulation): sessions of two AR(1) operator processes whose
feature levels are set from Table 2.6's expert and task-only columns, written as a dataset in the format of
:mod:`jaxprior.reward.dataset`. The thesis' data are the simulated operators of :mod:`jaxprior.reward.operators`;
these exist so that the dataset, prior and scoring tests need no excavator physics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import (MAX_STEPS, MIN_STEPS, SAMPLE_RATE_HZ, Dataset, load_dataset, summarize,
                                     write_index, write_session)


_SYNTH = {
    # operator: (power %, torque %, fuel %, AR(1) noise sd in % points, expected infractions per session)
    "expert": (15.0, 29.0, 4.0, 2.0, 1.5),
    "novice": (27.0, 50.0, 5.8, 6.0, 14.0),
}
_SYNTH_MAX_POWER_KW = 119.0  # the thesis' 119 kW engine (§2.2.2)
_SYNTH_MAX_TORQUE_NM = 700.0
_SYNTH_MAX_FUEL_LPH = 30.0
_SYNTH_INFRACTION_SHARE = {  # how a session's infractions spread over the counters
    "balls_knocked": 0.2, "barrels_knocked": 0.1, "barrels_touched": 0.15, "equipment_collisions": 0.1,
    "poles_fell": 0.1, "poles_touched": 0.2, "environment_collisions": 0.15,
}


def synthetic_session(rng: np.random.Generator, operator: str, steps: int) -> dict[str, np.ndarray]:
    """Columns of one session of a *synthetic* operator (``"expert"`` or ``"novice"``).

    Instantaneous engine power, torque and fuel rate are AR(1) processes (coefficient 0.95) around an
    operator level; the recorded ``*_avg_*`` features are their running means, as in Table 2.1.
    The levels are placed in the ranges Table 2.6 reports for experts and for the task-only policy,
    so that the two processes differ the way the thesis' operators do; counters are Poisson totals placed
    at random steps, redrawn until the Table 2.2 score falls on the operator's side of -25.
    """
    if operator not in _SYNTH:
        raise ValueError(f"synthetic_session: operator {operator!r} not in {sorted(_SYNTH)}")
    if not MIN_STEPS <= steps <= MAX_STEPS:
        raise ValueError(f"synthetic_session: steps={steps}, expected {MIN_STEPS}..{MAX_STEPS}")
    power, torque, fuel, sd, infractions = _SYNTH[operator]
    level_jitter = rng.normal(0.0, 0.05, 3) + 1.0  # operators of one kind differ a little

    def ar1(level: float, scale: float) -> np.ndarray:
        eps = rng.normal(0.0, scale, steps)
        x = np.empty(steps)
        x[0] = eps[0] * 3.0
        for t in range(1, steps):
            x[t] = 0.95 * x[t - 1] + eps[t]
        return np.clip(level + x, 0.0, 100.0)

    p = ar1(power * level_jitter[0], sd)
    q = np.clip(torque * level_jitter[1] + 1.6 * (p - power * level_jitter[0]) + rng.normal(0, sd / 2, steps), 0, 100)
    f = np.clip(fuel * level_jitter[2] + 0.2 * (p - power * level_jitter[0]), 0.1, 100)
    t_idx = np.arange(1, steps + 1)
    fuel_lph = f / 100.0 * _SYNTH_MAX_FUEL_LPH
    idle = p < 8.0
    cols: dict[str, np.ndarray] = {
        "step": np.arange(steps),
        "time_s": np.arange(steps) / SAMPLE_RATE_HZ,
        "engine_avg_power_pct": np.cumsum(p) / t_idx,
        "engine_torque_avg_pct": np.cumsum(q) / t_idx,
        "fuel_rate_avg_lph": np.cumsum(fuel_lph) / t_idx,
        "fuel_rate_avg_pct": np.cumsum(f) / t_idx,
        "current_power_kw": p / 100.0 * _SYNTH_MAX_POWER_KW,
        "engine_torque_nm": q / 100.0 * _SYNTH_MAX_TORQUE_NM,
        "fuel_used_l": np.cumsum(fuel_lph) / 3600.0 / SAMPLE_RATE_HZ,
        "idle_time_s": np.cumsum(idle) / SAMPLE_RATE_HZ,
        "engine_rpm_pct": np.clip(40.0 + 0.8 * p + rng.normal(0, 1.0, steps), 0, 100),
        "bucket_height_m": 1.5 + np.cumsum(rng.normal(0, 0.01, steps)),
        "bucket_angle_deg": 30.0 + np.cumsum(rng.normal(0, 0.2, steps)),
        "bucket_goal_distance": np.maximum(0.0, 10.2 * (1.0 - t_idx / steps) + rng.normal(0, 0.05, steps)),
    }
    expert = operator == "expert"
    for _ in range(1000):
        counts = {c: int(rng.poisson(infractions * share)) for c, share in _SYNTH_INFRACTION_SHARE.items()}
        if events.is_expert(events.score(counts)) == expert:
            break
    else:  # pragma: no cover - the rates above make this practically impossible
        raise RuntimeError(f"synthetic_session: no {operator} counter draw in 1000 tries")
    for c in events.COUNTERS:
        inc = np.zeros(steps, np.int64)
        np.add.at(inc, rng.integers(0, steps, counts[c]), 1)
        cols[c] = inc
    return cols


def write_synthetic_dataset(
    directory: str | Path,
    *,
    n_expert: int = 7,
    n_novice: int = 33,
    steps: tuple[int, int] = (300, 900),
    seed: int = 0,
) -> Dataset:
    """Writes ``n_expert + n_novice`` synthetic sessions (:func:`synthetic_session`) plus the index and
    returns the loaded dataset. Session lengths are uniform in ``steps`` (inclusive). Defaults mirror
    the thesis' 7 experts among 40 sessions."""
    lo, hi = steps
    if not MIN_STEPS <= lo <= hi <= MAX_STEPS:
        raise ValueError(f"write_synthetic_dataset: steps={steps}, expected {MIN_STEPS} <= lo <= hi <= {MAX_STEPS}")
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_expert + n_novice):
        operator = "expert" if i < n_expert else "novice"
        sid = f"{operator}_{i:03d}"
        cols = synthetic_session(rng, operator, int(rng.integers(lo, hi + 1)))
        write_session(directory, sid, cols)
        rows.append(summarize(sid, cols))
    write_index(directory, rows)
    return load_dataset(directory)
