"""Atari 100k evaluation: human-normalised scores, robust aggregates, stratified bootstrap CIs.

Thesis §3.4 evaluates DART by the human-normalised score (HNS, the formula under Table 3.1),

    HNS = (score_agent - score_random) / (score_human - score_random),

and reports, over the 26 games, the mean, median, interquartile mean (IQM), optimality gap (OG) and
the number of superhuman games, "following the evaluation guidelines" of Agarwal, Schwarzer, Castro,
Courville & Bellemare (2021), "Deep RL at the Edge of the Statistical Precipice" (NeurIPS), plus
performance profiles and probability of improvement (Fig. 3.2, Fig. 3.4). This module implements
those estimators from their definitions, on a ``runs x games`` matrix ``X`` of HNS:

* **mean / median**: of the per-game means over runs (``X.mean(runs)``), as in Agarwal et al.
* **IQM**: the mean of the middle 50 % of *all* ``runs x games`` scores. The number trimmed from each
  end is ``floor(n / 4)`` — the convention of Agarwal et al.'s reference code (``rliable``, which
  calls ``scipy.stats.trim_mean(x, 0.25)``) and the one the published Atari 100k numbers use: with
  it, IRIS's public 5 x 26 run matrix gives IQM 0.501 exactly as printed in Table 3.1, while exact
  fractional trimming gives 0.498. ``fractional=True`` gives the exact quartile-weighted mean (the
  two boundary scores weighted by the fraction of them inside [n/4, 3n/4]); the two agree whenever
  ``n`` is a multiple of 4.
* **optimality gap** (gamma = 1): ``mean(max(gamma - X, 0))`` over all runs and games.
* **#superhuman**: games whose mean HNS over runs is >= 1 (Table 3.1 row "#Superhuman").
* **stratified bootstrap**: each replicate resamples, independently for every game, the game's runs
  with replacement (games are the strata), and recomputes the statistic; the CI is the percentile
  interval of the replicates (Agarwal et al. §4 / rliable's ``percentile`` method). Default 2000
  replicates with a seeded ``numpy.random.Generator`` — reproducible, but not the same random draws
  as rliable's legacy global ``np.random``, so CIs agree with rliable only to Monte-Carlo error.
* **performance profile**: the fraction of run-game scores strictly above tau, over a tau grid
  (``per_game=True``: fraction of per-game means above tau), with stratified-bootstrap bands.
* **probability of improvement** P(X > Y): per game, the Mann-Whitney statistic
  ``P(x > y) + 0.5 P(x = y)`` over all run pairs, averaged over games; its CI resamples the runs of X
  and of Y independently within each game (rliable's ``StratifiedIndependentBootstrap``).

Choices that differ from, or go beyond, the thesis
--------------------------------------------------
* **Equal runs per game are required** for the aggregate matrix (as in rliable): a CSV whose games
  have different numbers of seeds is rejected with the count of every game, because the IQM / OG
  over a ragged matrix would weight games by their seed count. Games themselves may be a subset of
  the 26 (a CPU run on a few games); every aggregate is then over the games present, and comparisons
  with published methods use the same subset.
* Plain NumPy, not JAX: evaluation runs once on the host, after training, and is not on the hot path.
* The thesis' published columns are means over seeds; probability of improvement and profiles "ours
  vs published" therefore treat each published column as a *single-run* matrix (the thesis itself
  used the per-run data of Micheli et al. 2023 for Fig. 3.4; only IRIS's are public). With one
  published run, P(ours > method) still gets a CI, from resampling our runs only.

Command line (``jaxprior metrics atari SCORES.csv ...``): :func:`jaxprior.metrics_cli.main`.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import pathlib
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from jaxprior.eval.atari_scores import GAMES, HUMAN, PUBLISHED, RANDOM, canonical_game

#: Names of the aggregate metrics, in the order they are printed and returned.
AGGREGATES: tuple[str, ...] = ("mean", "median", "iqm", "optimality_gap", "superhuman")

#: Default tau grid of the performance profile (HNS 0 .. 8, step 0.1).
DEFAULT_TAUS = np.linspace(0.0, 8.0, 81)

REQUIRED_COLUMNS: tuple[str, ...] = ("game", "seed", "score")


class ScoresFileError(ValueError):
    """A scores file (or table) that cannot be read; the message names file, line and column."""


# ----------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScoreTable:
    """Raw scores, one per (game, seed): ``scores[game]`` is aligned with ``seeds[game]``.

    ``games`` lists the games present, in the canonical order of :data:`GAMES`.
    """

    games: tuple[str, ...]
    seeds: Mapping[str, tuple[str, ...]]
    scores: Mapping[str, np.ndarray]
    source: str = "<scores>"
    #: ``(where, protocol)`` of every row whose ``protocol`` column is not :data:`PROTOCOL` (capped episodes)
    off_protocol: tuple = ()
    #: the games (ALE names as written in the file) of those rows
    off_protocol_games: tuple = ()

    def runs_per_game(self) -> dict[str, int]:
        return {g: len(self.seeds[g]) for g in self.games}

    def matrix(self) -> np.ndarray:
        """Raw scores as a ``(runs, games)`` matrix; every game must have the same number of runs."""
        counts = self.runs_per_game()
        if len(set(counts.values())) != 1:
            detail = ", ".join(f"{g}: {n}" for g, n in counts.items())
            raise ScoresFileError(
                f"{self.source}: every game needs the same number of runs (seeds) for the stratified "
                f"bootstrap over a runs x games matrix, got {detail}; drop the extra seeds or add the missing ones"
            )
        return np.stack([np.asarray(self.scores[g], np.float64) for g in self.games], axis=1)


def _parse_rows(rows: Iterable[tuple[str, str, str, str]], source: str) -> ScoreTable:
    """Validate ``(where, game, seed, score)`` tuples; ``where`` prefixes every error message."""
    first_seen: dict[tuple[str, str], str] = {}
    seeds: dict[str, list[str]] = {}
    values: dict[str, list[float]] = {}
    for where, game_raw, seed_raw, score_raw in rows:
        try:
            game = canonical_game(game_raw)
        except KeyError:
            raise ScoresFileError(
                f"{where}: column 'game': unknown Atari-100k game {str(game_raw).strip()!r}; expected one of "
                f"(exact ALE name, any case): {', '.join(GAMES)}"
            ) from None
        seed = str(seed_raw).strip()
        if seed == "" or seed.lower() == "nan":
            raise ScoresFileError(f"{where}: column 'seed': expected a seed label, got an empty value")
        text = str(score_raw).strip()
        try:
            score = float(text)
        except ValueError:
            raise ScoresFileError(f"{where}: column 'score': expected a number, got {text!r}") from None
        if not math.isfinite(score):
            raise ScoresFileError(f"{where}: column 'score': expected a finite number, got {text!r}")
        key = (game, seed)
        if key in first_seen:
            raise ScoresFileError(
                f"{where}: duplicate (game, seed) = ({game}, {seed}); first given at {first_seen[key]}"
            )
        first_seen[key] = where
        seeds.setdefault(game, []).append(seed)
        values.setdefault(game, []).append(score)
    if not seeds:
        raise ScoresFileError(f"{source}: no score rows; expected one row per (game, seed) with columns game, seed, score")
    games = tuple(g for g in GAMES if g in seeds)
    return ScoreTable(
        games=games,
        seeds={g: tuple(seeds[g]) for g in games},
        scores={g: np.asarray(values[g], np.float64) for g in games},
        source=source,
    )


#: The ``protocol`` value of a score evaluated as Atari 100k asks (test episodes up to 108,000 frames).
PROTOCOL = "atari100k"


def load_scores_csv(path: str | os.PathLike) -> ScoreTable:
    """Read a scores CSV with columns ``game, seed, score`` (one row per run and game).

    An optional ``protocol`` column (written by ``jaxprior dart train``'s ``eval.csv``) says how a score was
    evaluated: rows whose value is not :data:`PROTOCOL` (e.g. ``capped_2000_frames``) are listed in
    :attr:`ScoreTable.off_protocol`, and ``jaxprior metrics`` refuses them unless ``--allow-capped`` is given.

    Column names are matched case-insensitively; extra columns are ignored. Game names are the ALE
    names of :data:`GAMES`, matched exactly but case-insensitively. Errors (:class:`ScoresFileError`)
    name the file, the 1-based line and the column: missing column, unknown game, empty seed,
    non-numeric or non-finite score, duplicate (game, seed), wrong number of fields.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "no such file"
        raise ScoresFileError(f"{path}: {what}; expected a CSV file with columns game, seed, score")
    try:
        return _read_scores_csv(path)
    except UnicodeDecodeError as err:
        raise ScoresFileError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start}); expected a CSV with "
                              "columns game, seed, score") from None
    except csv.Error as err:
        raise ScoresFileError(f"{path}: not a readable CSV ({err}); expected columns game, seed, score") from None


def _read_scores_csv(path: pathlib.Path) -> ScoreTable:
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            raise ScoresFileError(f"{path}:1: empty file; expected a header line with columns game, seed, score")
        names = [h.strip().lower() for h in header]
        for col in REQUIRED_COLUMNS:
            if names.count(col) != 1:
                what = "missing column" if col not in names else "column given more than once:"
                raise ScoresFileError(
                    f"{path}:1: {what} {col!r}; expected columns game, seed, score, header has: {', '.join(header)}"
                )
        index = {col: names.index(col) for col in REQUIRED_COLUMNS}
        protocol_col = names.index("protocol") if names.count("protocol") == 1 else None
        off: list = []
        off_games: list = []

        def rows():
            for row in reader:
                line = reader.line_num
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise ScoresFileError(
                        f"{path}:{line}: expected {len(header)} fields ({', '.join(header)}), got {len(row)}"
                    )
                if protocol_col is not None and row[protocol_col].strip() != PROTOCOL:
                    off.append((f"{path}:{line}", row[protocol_col].strip()))
                    off_games.append(row[index["game"]].strip())
                yield (f"{path}:{line}", row[index["game"]], row[index["seed"]], row[index["score"]])

        table = _parse_rows(rows(), str(path))
        return dataclasses.replace(table, off_protocol=tuple(off), off_protocol_games=tuple(dict.fromkeys(off_games)))


def table_from_frame(frame: Any, source: str = "<DataFrame>") -> ScoreTable:
    """A :class:`ScoreTable` from a DataFrame-like object with columns game, seed, score.

    Duck-typed (``frame.columns`` and ``frame[column]``), so pandas is not a dependency; error
    messages name the row (0-based position) and the column.
    """
    columns = [str(c).strip().lower() for c in frame.columns]
    original = list(frame.columns)
    for col in REQUIRED_COLUMNS:
        if col not in columns:
            raise ScoresFileError(
                f"{source}: missing column {col!r}; expected columns game, seed, score, got: {', '.join(map(str, original))}"
            )
    data = {col: list(frame[original[columns.index(col)]]) for col in REQUIRED_COLUMNS}
    rows = (
        (f"{source} row {i}", g, s, v) for i, (g, s, v) in enumerate(zip(data["game"], data["seed"], data["score"]))
    )
    return _parse_rows(rows, source)


def table_from_mapping(scores: Mapping[str, Sequence[float]], source: str = "<mapping>") -> ScoreTable:
    """A :class:`ScoreTable` from ``{game: [score of run 0, run 1, ...]}`` (seeds become 0, 1, ...)."""
    def text(v: Any) -> str:
        return repr(float(v)) if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else str(v)

    rows = (
        (f"{source}[{game!r}][{i}]", game, str(i), text(v))
        for game, values in scores.items()
        for i, v in enumerate(np.atleast_1d(np.asarray(values, dtype=object)).ravel())
    )
    return _parse_rows(rows, source)


def as_table(source: Any) -> ScoreTable:
    """Accept a CSV path, a :class:`ScoreTable`, a DataFrame-like object, or ``{game: scores}``."""
    if isinstance(source, ScoreTable):
        return source
    if isinstance(source, (str, os.PathLike)):
        return load_scores_csv(source)
    if hasattr(source, "columns"):
        return table_from_frame(source)
    if isinstance(source, Mapping):
        return table_from_mapping(source)
    raise TypeError(
        f"expected a CSV path, ScoreTable, DataFrame with columns game/seed/score or {{game: scores}}, "
        f"got {type(source).__name__}"
    )


# ----------------------------------------------------------------------------------------------------
# Normalisation and aggregates
# ----------------------------------------------------------------------------------------------------


def human_normalized(scores: Any, games: Sequence[str] | None = None) -> Any:
    """Human-normalised score (formula under thesis Table 3.1) with the Table 3.1 random/human scores.

    * ``{game: raw}`` (scalars or arrays) -> ``{game: hns}`` with the same shapes;
    * a :class:`ScoreTable` -> ``{game: hns array over its runs}``;
    * an array whose last axis is the games, with ``games`` naming them -> array of the same shape.
    """
    if isinstance(scores, ScoreTable):
        scores = scores.scores
    if isinstance(scores, Mapping):
        out = {}
        for g, v in scores.items():
            game = canonical_game(g)
            out[game] = (np.asarray(v, np.float64) - RANDOM[game]) / (HUMAN[game] - RANDOM[game])
        return out
    if games is None:
        raise TypeError("human_normalized: an array needs `games` naming its last axis")
    arr = np.asarray(scores, np.float64)
    names = [canonical_game(g) for g in games]
    if arr.ndim == 0 or arr.shape[-1] != len(names):
        raise ValueError(f"human_normalized: last axis of scores must have {len(names)} games, got shape {arr.shape}")
    lo = np.asarray([RANDOM[g] for g in names])
    hi = np.asarray([HUMAN[g] for g in names])
    return (arr - lo) / (hi - lo)


def _check(x: Any, name: str = "scores") -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim < 2 or x.shape[-1] == 0 or x.shape[-2] == 0:
        raise ValueError(f"{name}: expected a (..., runs, games) matrix with at least one run and game, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: expected finite scores, got NaN or inf")
    return x


def aggregate_mean(x: np.ndarray) -> np.ndarray:
    """Mean over games of the per-game mean over runs; ``x`` is ``(..., runs, games)``."""
    x = _check(x)
    return x.mean(-2).mean(-1)


def aggregate_median(x: np.ndarray) -> np.ndarray:
    """Median over games of the per-game mean over runs."""
    x = _check(x)
    return np.median(x.mean(-2), axis=-1)


def aggregate_iqm(x: np.ndarray, fractional: bool = False) -> np.ndarray:
    """Interquartile mean of all run-game scores (Agarwal et al. 2021); see the module docstring.

    ``fractional=False`` trims ``floor(n/4)`` scores from each end (rliable / scipy convention, the one
    behind the published numbers); ``fractional=True`` weights the two boundary order statistics by
    the fraction of their unit interval inside ``[n/4, 3n/4]``.
    """
    x = _check(x)
    flat = np.sort(x.reshape(*x.shape[:-2], -1), axis=-1)
    n = flat.shape[-1]
    if not fractional:
        k = (n * 25) // 100
        return flat[..., k : n - k].mean(-1)
    i = np.arange(n, dtype=np.float64)
    w = np.clip(np.minimum(i + 1.0, 0.75 * n) - np.maximum(i, 0.25 * n), 0.0, 1.0)
    return (flat * w).sum(-1) / w.sum()


def optimality_gap(x: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """Mean over all run-game scores of ``max(gamma - x, 0)`` (Agarwal et al. 2021, gamma = 1)."""
    x = _check(x)
    return np.maximum(gamma - x, 0.0).mean(axis=(-2, -1))


def superhuman_count(x: np.ndarray, threshold: float = 1.0) -> np.ndarray:
    """Number of games whose mean HNS over runs is >= ``threshold`` (Table 3.1 "#Superhuman")."""
    x = _check(x)
    return (x.mean(-2) >= threshold).sum(-1)


def aggregate_functions(fractional_iqm: bool = False) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """The five aggregates by name, each mapping ``(..., runs, games)`` to ``(...)``."""
    return {
        "mean": aggregate_mean,
        "median": aggregate_median,
        "iqm": lambda x: aggregate_iqm(x, fractional=fractional_iqm),
        "optimality_gap": optimality_gap,
        "superhuman": superhuman_count,
    }


def aggregates(x: np.ndarray, fractional_iqm: bool = False) -> dict[str, float]:
    """Point estimates of the five aggregates of a ``(runs, games)`` HNS matrix."""
    x = _check(x)
    out = {k: float(f(x)) for k, f in aggregate_functions(fractional_iqm).items()}
    out["superhuman"] = int(out["superhuman"])
    return out


# ----------------------------------------------------------------------------------------------------
# Stratified bootstrap
# ----------------------------------------------------------------------------------------------------


def _resample(x: np.ndarray, rng: np.random.Generator, reps: int) -> np.ndarray:
    """``reps`` stratified resamples of ``(runs, games)``: runs with replacement, per game."""
    runs, games = x.shape
    idx = rng.integers(0, runs, size=(reps, runs, games))
    return x[idx, np.arange(games)]


def _chunks(reps: int, per_chunk: int) -> Iterable[int]:
    done = 0
    while done < reps:
        n = min(per_chunk, reps - done)
        yield n
        done += n


def _chunk_size(elements_per_rep: int, budget: int = 4_000_000) -> int:
    return max(1, budget // max(1, elements_per_rep))


def _percentile_interval(samples: np.ndarray, level: float) -> tuple[np.ndarray, np.ndarray]:
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(samples, [alpha, 1.0 - alpha], axis=0)
    return lo, hi


def _check_boot_args(reps: int, level: float) -> None:
    if int(reps) != reps or reps < 1:
        raise ValueError(f"bootstrap: reps must be a positive integer, got {reps!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap: level must be in (0, 1), got {level!r}")


def stratified_bootstrap(
    x: np.ndarray,
    statistics: Mapping[str, Callable[[np.ndarray], np.ndarray]],
    reps: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Percentile CIs of several statistics of a ``(runs, games)`` matrix from the same resamples.

    Each statistic maps a batch ``(b, runs, games)`` to ``(b, ...)``. Returns ``{name: (lo, hi)}``.
    Reproducible: the same ``seed`` gives the same intervals.
    """
    x = _check(x)
    if x.ndim != 2:
        raise ValueError(f"stratified_bootstrap: expected a (runs, games) matrix, got shape {x.shape}")
    _check_boot_args(reps, level)
    rng = np.random.default_rng(seed)
    collected: dict[str, list[np.ndarray]] = {k: [] for k in statistics}
    for n in _chunks(int(reps), _chunk_size(x.size)):
        batch = _resample(x, rng, n)
        for k, f in statistics.items():
            collected[k].append(np.asarray(f(batch), np.float64))
    return {k: _percentile_interval(np.concatenate(v, axis=0), level) for k, v in collected.items()}


def aggregate_intervals(
    x: np.ndarray, reps: int = 2000, seed: int = 0, level: float = 0.95, fractional_iqm: bool = False
) -> dict[str, tuple[float, float]]:
    """Stratified-bootstrap percentile CIs of the five aggregates of a ``(runs, games)`` HNS matrix."""
    cis = stratified_bootstrap(x, aggregate_functions(fractional_iqm), reps=reps, seed=seed, level=level)
    return {k: (float(lo), float(hi)) for k, (lo, hi) in cis.items()}


# ----------------------------------------------------------------------------------------------------
# Performance profiles and probability of improvement
# ----------------------------------------------------------------------------------------------------


def performance_profile(x: np.ndarray, taus: Sequence[float] | None = None, per_game: bool = False) -> np.ndarray:
    """Fraction of run-game scores ``> tau`` for each tau (``per_game``: of per-game mean scores).

    ``x`` is ``(..., runs, games)``; the result is ``(..., len(taus))``.
    """
    x = _check(x)
    taus = DEFAULT_TAUS if taus is None else np.asarray(taus, np.float64)
    if per_game:
        return (x.mean(-2)[..., None] > taus).mean(-2)
    flat = x.reshape(*x.shape[:-2], -1)
    return (flat[..., None] > taus).mean(-2)


def performance_profile_ci(
    x: np.ndarray,
    taus: Sequence[float] | None = None,
    per_game: bool = False,
    reps: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(taus, profile, lower band, upper band)`` with stratified-bootstrap percentile bands."""
    taus = DEFAULT_TAUS if taus is None else np.asarray(taus, np.float64)
    point = performance_profile(x, taus, per_game)
    (lo, hi), = stratified_bootstrap(
        x, {"profile": lambda b: performance_profile(b, taus, per_game)}, reps=reps, seed=seed, level=level
    ).values()
    return taus, point, lo, hi


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y): per game the Mann-Whitney ``P(x > y) + P(x = y) / 2`` over run pairs, mean over games.

    ``x`` is ``(..., runs_x, games)``, ``y`` is ``(..., runs_y, games)`` with the same games in the same
    order. Invariant to any increasing affine map per game, so raw scores and HNS give the same value.
    """
    x, y = _check(x, "x"), _check(y, "y")
    if x.shape[-1] != y.shape[-1]:
        raise ValueError(f"probability_of_improvement: x has {x.shape[-1]} games, y has {y.shape[-1]}; they must match")
    a = x[..., :, None, :]
    b = y[..., None, :, :]
    per_game = ((a > b).astype(np.float64) + 0.5 * (a == b)).mean(axis=(-3, -2))
    return per_game.mean(-1)


def probability_of_improvement_ci(
    x: np.ndarray, y: np.ndarray, reps: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """``(P(X > Y), lower, upper)``; CI from resampling the runs of X and Y independently per game."""
    x, y = _check(x, "x"), _check(y, "y")
    if x.ndim != 2 or y.ndim != 2:
        raise ValueError(f"probability_of_improvement_ci: expected (runs, games) matrices, got {x.shape} and {y.shape}")
    point = float(probability_of_improvement(x, y))
    _check_boot_args(reps, level)
    rng = np.random.default_rng(seed)
    samples = []
    per_rep = x.shape[0] * y.shape[0] * x.shape[1]
    for n in _chunks(int(reps), _chunk_size(per_rep)):
        xb = _resample(x, rng, n)
        yb = _resample(y, rng, n)
        samples.append(probability_of_improvement(xb, yb))
    lo, hi = _percentile_interval(np.concatenate(samples), level)
    return point, float(lo), float(hi)


def published_matrix(method: str, games: Sequence[str]) -> np.ndarray:
    """A published Table 3.1 column as a single-run ``(1, games)`` HNS matrix (see module docstring)."""
    raw = np.asarray([[PUBLISHED[method][g] for g in games]])
    return human_normalized(raw, games)


# ----------------------------------------------------------------------------------------------------
# Summary and command line
# ----------------------------------------------------------------------------------------------------


def summarize(
    source: Any, reps: int = 2000, seed: int = 0, level: float = 0.95, fractional_iqm: bool = False
) -> dict[str, Any]:
    """All aggregates of a scores table with stratified-bootstrap CIs.

    ``source``: a CSV path (see :func:`load_scores_csv`), a :class:`ScoreTable`, a DataFrame-like
    object with columns game/seed/score, or ``{game: [scores over runs]}``.

    Returns a JSON-ready dict with keys ``mean, median, iqm, optimality_gap, superhuman`` (point
    estimates), ``ci`` (``{metric: [lo, hi]}``), ``per_game`` (mean HNS over runs), ``per_game_raw``
    (mean raw score), ``games``, ``n_games``, ``n_runs``, ``reps``, ``seed``, ``level``, ``source``.
    """
    table = as_table(source)
    raw = table.matrix()
    hns = human_normalized(raw, table.games)
    point = aggregates(hns, fractional_iqm)
    cis = aggregate_intervals(hns, reps=reps, seed=seed, level=level, fractional_iqm=fractional_iqm)
    out: dict[str, Any] = dict(point)
    out["ci"] = {k: [cis[k][0], cis[k][1]] for k in AGGREGATES}
    out["per_game"] = {g: float(v) for g, v in zip(table.games, hns.mean(0))}
    out["per_game_raw"] = {g: float(v) for g, v in zip(table.games, raw.mean(0))}
    out.update(games=list(table.games), n_games=len(table.games), n_runs=int(raw.shape[0]), reps=int(reps),
               seed=int(seed), level=float(level), source=table.source)
    return out
