"""Operator-session dataset of thesis chapter 2 (§2.2.3, Tables 2.1-2.3): file format, loader, checks.

The thesis records 40 excavator-simulator sessions (Vortex, 60 Hz), ranks each by the Table 2.2 score
and trains its priors on 5 of the 7 expert sessions (§2.2.5). Our sessions come from the open MJX
excavator (``jaxprior.envs.excavator``) or from real simulator logs; both are read by this one loader,
so the format below is the contract between a recorder and the priors.

File format (specification)
---------------------------
A dataset is a directory ``DIR`` holding one CSV file per session, ``DIR/<session_id>.csv``, and an
index ``DIR/index.csv``. Files are comma-separated UTF-8 text with one header line; every value is a
plain decimal number (``1``, ``-0.25``, ``3.5e-05``); empty cells, ``nan`` and ``inf`` are rejected.
``session_id`` is the file stem: letters, digits, ``_``, ``-`` and ``.``, not ``index``.

Session file: **one row per simulator step at 60 Hz** (§2.2.2), 48 to 2000 rows (the range of the
thesis' sessions, §2.2.3). Required columns (any order; further numeric columns, e.g. the track ground
pressures of Table 2.1, are allowed, kept and checked for numbers/finiteness only):

=========================  =====  =================================================================
column                     unit   meaning
=========================  =====  =================================================================
``step``                   --     0, 1, ..., T-1 (integers, consecutive)
``time_s``                 s      simulation time of the row, strictly increasing (nominally step/60)
``engine_avg_power_pct``   %      engine power averaged over the elapsed session time / max power
``engine_torque_avg_pct``  %      engine torque averaged over the elapsed session time / max torque
``fuel_rate_avg_lph``      L/h    fuel-consumption rate averaged over the elapsed session time
``fuel_rate_avg_pct``      %      the same average relative to the maximum (rated-power) fuel rate
``current_power_kw``       kW     instantaneous engine power
``engine_torque_nm``       N m    instantaneous engine torque
``fuel_used_l``            L      fuel consumed since the start of the session (cumulative)
``idle_time_s``            s      cumulative engine idle duration
``engine_rpm_pct``         %      instantaneous engine speed / max speed
``bucket_height_m``        m      bucket height above the ground
``bucket_angle_deg``       deg    bucket angle with respect to the ground
``<counter>``              count  for each name of :data:`jaxprior.envs.excavator.events.COUNTERS`: the
                                  number of such infractions *during this step* (an increment, a
                                  non-negative integer; the session total is the column sum)
``bucket_goal_distance``   m      distance between the bucket and the goal position (Table 2.5)
=========================  =====  =================================================================

Index file ``index.csv``: exactly the columns ``session_id, score, expert, steps`` and the seven
counters (:data:`INDEX_COLUMNS`), one row per session file. ``steps`` is the session's row count, each
counter its session total, ``score`` the Table 2.2 score of those totals
(:func:`jaxprior.envs.excavator.events.score`, floored at -100) and ``expert`` is ``1`` when score > -25 and
``0`` otherwise (``true``/``false`` are read too). :func:`load_dataset` re-derives all of these from the
session files and rejects any disagreement.

Every defect raises :class:`DatasetError` (a ``ValueError``) whose message starts with the file path
and names the column (and row where there is one): missing column, non-numeric cell, NaN/inf, a
session shorter than 48 or longer than 2000 steps, a negative or fractional counter, an index that
disagrees with its session files, or a session file the index does not list.

Deviation from the thesis: the thesis does not publish its file layout; this one is ours. The selection
of Table 2.1 features recorded is the subset the MJX excavator can produce (bucket self-contact, idle
count, average RPM and the track pressures are optional extra columns).

The tests write datasets of two *synthetic* operator processes in this format (``tests/synthetic_operators.py``);
they are not thesis data and produce no thesis figure.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from jaxprior.envs.excavator import events

__all__ = [
    "DatasetError",
    "SAMPLE_RATE_HZ",
    "MIN_STEPS",
    "MAX_STEPS",
    "INDEX_FILE",
    "FEATURE_UNITS",
    "FEATURE_COLUMNS",
    "DYNAMIC_FEATURES",
    "SESSION_COLUMNS",
    "INDEX_COLUMNS",
    "Session",
    "IndexRow",
    "Dataset",
    "ExpertSplit",
    "summarize",
    "write_session",
    "write_index",
    "load_session",
    "load_index",
    "load_dataset",
    "dataset_calibration",
    "split_experts",
]


class DatasetError(ValueError):
    """A dataset file is malformed or inconsistent; the message names the file and the column."""


SAMPLE_RATE_HZ = 60.0
"""One row per physics step; the thesis simulator updates at 60 Hz (§2.2.2)."""

MIN_STEPS = 48
MAX_STEPS = 2000
"""Shortest and longest session of the thesis dataset (§2.2.3); sessions outside are rejected."""

INDEX_FILE = "index.csv"

FEATURE_UNITS: Mapping[str, str] = {
    "engine_avg_power_pct": "%",
    "engine_torque_avg_pct": "%",
    "fuel_rate_avg_lph": "L/h",
    "fuel_rate_avg_pct": "%",
    "current_power_kw": "kW",
    "engine_torque_nm": "N m",
    "fuel_used_l": "L",
    "idle_time_s": "s",
    "engine_rpm_pct": "%",
    "bucket_height_m": "m",
    "bucket_angle_deg": "deg",
}
"""Recorded Table 2.1 dynamic features and their units (see the module docstring)."""

FEATURE_COLUMNS = tuple(FEATURE_UNITS)

DYNAMIC_FEATURES = ("engine_avg_power_pct", "engine_torque_avg_pct", "fuel_rate_avg_lph")
"""Inputs of the dynamics prior (Table 2.3): average engine power, average engine torque and average
fuel-consumption rate. The rate in L/h is the Table 2.1 feature, and Table 2.6's fuel row ("in %", experts 3-5)
reads as the same L/h (jaxprior/envs/excavator/engine.py says why); ``fuel_rate_avg_pct`` is the same quantity
as a percentage of the rated-power rate, so either serves the prior (it standardises its inputs anyway)."""

SESSION_COLUMNS = ("step", "time_s", *FEATURE_COLUMNS, *events.COUNTERS, "bucket_goal_distance")
"""Columns every session file must have."""

INDEX_COLUMNS = ("session_id", "score", "expert", "steps", *events.COUNTERS)
"""The exact column set of ``index.csv``."""

_INT_COLUMNS = frozenset(("step", *events.COUNTERS))

INCREMENT_COLUMNS = (*events.COUNTERS, "bucket_self_contact")
"""Columns that count events *during* a row (summed when :meth:`Session.at_rate` merges rows); every other
column is a state read at the row's end (an elapsed-time average, a cumulative total, a distance)."""
_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
_SCORE_TOL = 1e-6


def _check_session_id(session_id: Any, where: str) -> str:
    if not isinstance(session_id, str) or not _ID_RE.match(session_id) or session_id in ("index", ".", ".."):
        raise DatasetError(
            f"{where}: column 'session_id': {session_id!r} is not a valid session id; expected a non-empty "
            "string of letters, digits, '_', '-' or '.', not 'index'"
        )
    return session_id


# ----------------------------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Session:
    """One recorded session: ``columns`` maps each column name to a ``(steps,)`` array.

    ``step`` and the counters are ``int64``, every other column ``float64``. ``path`` is the file it
    was read from (``None`` for an in-memory session).
    """

    session_id: str
    columns: Mapping[str, np.ndarray]
    path: Path | None = None

    @property
    def steps(self) -> int:
        return int(len(self.columns["step"]))

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise DatasetError(
                f"{self.path or self.session_id}: column {name!r} is not in the session; it has "
                f"{sorted(self.columns)}"
            ) from None

    def features(self, names: Sequence[str] = DYNAMIC_FEATURES) -> np.ndarray:
        """``(steps, len(names))`` float64 matrix of the named columns."""
        return np.stack([np.asarray(self[n], np.float64) for n in names], axis=-1)

    def counter_increments(self, names: Sequence[str] = events.COUNTERS) -> np.ndarray:
        """``(steps, len(names))`` int64 matrix of per-step counter increments."""
        return np.stack([np.asarray(self[n], np.int64) for n in names], axis=-1)

    def counter_totals(self) -> dict[str, int]:
        return {name: int(self[name].sum()) for name in events.COUNTERS}

    def at_rate(self, frames_per_step: int) -> "Session":
        """The session as an agent acting every ``frames_per_step`` rows (60 Hz frames) records it.

        Row ``j`` stands for the frames ``[j k, (j + 1) k)``: the :data:`INCREMENT_COLUMNS` are summed over
        them and every other column is read at the block's last frame, which is what the excavator env
        reports at the end of an agent step of ``ExcavatorConfig.frames_per_step = k`` frames (its info
        holds the step's events and the running averages after it). A last, shorter block is kept, so the
        session's end and its counter totals are unchanged. ``step`` counts the agent steps 0, 1, ...;
        ``time_s`` is the block end's time. ``frames_per_step = 1`` returns the session itself.
        """
        k = int(frames_per_step)
        if k < 1:
            raise ValueError(f"Session.at_rate: frames_per_step must be a positive integer, got {frames_per_step!r}")
        if k == 1:
            return self
        n = self.steps
        starts = np.arange(0, n, k)
        ends = np.minimum(starts + k, n) - 1
        columns = {}
        for name, values in self.columns.items():
            values = np.asarray(values)
            columns[name] = np.add.reduceat(values, starts) if name in INCREMENT_COLUMNS else values[ends]
        columns["step"] = np.arange(len(starts), dtype=np.int64)
        return Session(self.session_id, columns, self.path)


@dataclasses.dataclass(frozen=True)
class IndexRow:
    """One row of ``index.csv``: session totals, their score and the expert flag."""

    session_id: str
    score: float
    expert: bool
    steps: int
    counts: Mapping[str, int]

    def as_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "score": self.score,
            "expert": self.expert,
            "steps": self.steps,
            **{k: int(self.counts[k]) for k in events.COUNTERS},
        }


def summarize(session_id: str, columns: Mapping[str, np.ndarray] | Session) -> IndexRow:
    """The index row of a session: counter totals, Table 2.2 score, expert flag (score > -25), steps."""
    cols = columns.columns if isinstance(columns, Session) else columns
    missing = [c for c in events.COUNTERS if c not in cols]
    if missing:
        raise DatasetError(f"session {session_id!r}: column {missing[0]!r} missing; counters needed: {events.COUNTERS}")
    counts = {c: int(np.asarray(cols[c]).sum()) for c in events.COUNTERS}
    sc = events.score(counts)
    steps = len(np.asarray(cols[events.COUNTERS[0]]))
    return IndexRow(session_id, sc, events.is_expert(sc), steps, counts)


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Sessions of a dataset directory, in index order, with their (checked) index rows."""

    directory: Path
    sessions: Mapping[str, Session]
    index: Mapping[str, IndexRow]

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(self.index)

    @property
    def expert_ids(self) -> tuple[str, ...]:
        return tuple(i for i, row in self.index.items() if row.expert)

    @property
    def novice_ids(self) -> tuple[str, ...]:
        return tuple(i for i, row in self.index.items() if not row.expert)

    def __getitem__(self, session_id: str) -> Session:
        try:
            return self.sessions[session_id]
        except KeyError:
            raise DatasetError(f"{self.directory / INDEX_FILE}: column 'session_id' has no session {session_id!r}") from None

    def at_rate(self, frames_per_step: int) -> "Dataset":
        """Every session resampled with :meth:`Session.at_rate` (the index, made from the 60 Hz rows, is kept)."""
        if int(frames_per_step) == 1:
            return self
        return Dataset(self.directory, {sid: s.at_rate(frames_per_step) for sid, s in self.sessions.items()}, self.index)


@dataclasses.dataclass(frozen=True)
class ExpertSplit:
    """Thesis §2.2.5 split: priors train on ``train`` experts, the rest (held-out experts, novices) evaluate."""

    train: tuple[str, ...]
    heldout: tuple[str, ...]
    novices: tuple[str, ...]

    @property
    def evaluation(self) -> tuple[str, ...]:
        return self.heldout + self.novices


# ----------------------------------------------------------------------------------------------------
# Checks shared by writer and loader
# ----------------------------------------------------------------------------------------------------


def _check_columns(columns: Mapping[str, np.ndarray], where: str) -> dict[str, np.ndarray]:
    """Validates in-memory session columns; returns them as int64/float64 arrays (required first)."""
    missing = [c for c in SESSION_COLUMNS if c not in columns]
    if missing:
        raise DatasetError(
            f"{where}: column {missing[0]!r} is missing" + (f" (also {missing[1:]})" if len(missing) > 1 else "")
            + f"; a session file needs the columns {list(SESSION_COLUMNS)}"
        )
    order = list(SESSION_COLUMNS) + [c for c in columns if c not in SESSION_COLUMNS]
    out: dict[str, np.ndarray] = {}
    length = None
    for name in order:
        if not isinstance(name, str) or not name or "," in name or name != name.strip():
            raise DatasetError(f"{where}: column name {name!r} is not a plain non-empty name without commas")
        raw = np.asarray(columns[name])
        if raw.ndim != 1:
            raise DatasetError(f"{where}: column {name!r} has shape {raw.shape}; expected a 1-D array (one value per step)")
        real = np.issubdtype(raw.dtype, np.number) and not np.issubdtype(raw.dtype, np.complexfloating)
        if not (real or raw.dtype == np.bool_):
            raise DatasetError(f"{where}: column {name!r} has dtype {raw.dtype}; expected real numbers")
        values = raw.astype(np.float64)
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise DatasetError(f"{where}: column {name!r} row {bad[0]}: value {values[bad[0]]} is not finite (NaN/inf)")
        if length is None:
            length = len(values)
        elif len(values) != length:
            raise DatasetError(
                f"{where}: column {name!r} has {len(values)} rows but column 'step' has {length}; all columns "
                "need one value per step"
            )
        if name in _INT_COLUMNS:
            frac = np.flatnonzero(values != np.round(values))
            if frac.size:
                raise DatasetError(f"{where}: column {name!r} row {frac[0]}: {values[frac[0]]} is not an integer")
            out[name] = values.astype(np.int64)
        else:
            out[name] = values
    assert length is not None
    if not MIN_STEPS <= length <= MAX_STEPS:
        raise DatasetError(
            f"{where}: column 'step' has {length} rows; a session must have {MIN_STEPS} to {MAX_STEPS} steps "
            "(thesis §2.2.3)"
        )
    step = out["step"]
    wrong = np.flatnonzero(step != np.arange(length))
    if wrong.size:
        raise DatasetError(
            f"{where}: column 'step' row {wrong[0]}: value {step[wrong[0]]}, expected {wrong[0]} (steps 0, 1, ..., T-1)"
        )
    not_increasing = np.flatnonzero(np.diff(out["time_s"]) <= 0)
    if not_increasing.size:
        r = not_increasing[0] + 1
        raise DatasetError(
            f"{where}: column 'time_s' row {r}: {out['time_s'][r]} does not increase (previous {out['time_s'][r - 1]})"
        )
    for name in events.COUNTERS:
        neg = np.flatnonzero(out[name] < 0)
        if neg.size:
            raise DatasetError(
                f"{where}: column {name!r} row {neg[0]}: {out[name][neg[0]]} is negative; counters are "
                "per-step increments (>= 0)"
            )
    return out


def _format_column(values: np.ndarray, integer: bool) -> list[str]:
    # tolist() gives Python numbers, whose repr is the shortest text that reads back to the same float.
    if integer:
        return [str(v) for v in values.astype(np.int64).tolist()]
    return [repr(v) for v in values.astype(np.float64).tolist()]


def _write_csv(path: Path, header: Sequence[str], columns: Sequence[list[str]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(zip(*columns))
    tmp.replace(path)


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.is_file():
        session = path.suffix == ".csv" and path.name != INDEX_FILE
        raise DatasetError(f"{path}: file not found" + ("; expected an operator session CSV (`jaxprior reward "
                                                        "make-dataset --out DIR` writes DIR/operator_NNN.csv)" if session else ""))
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise DatasetError(f"{path}: cannot be read as a UTF-8 CSV file ({type(err).__name__}: {err})") from err
    if not rows or not any(cell.strip() for cell in rows[0]):
        raise DatasetError(f"{path}: the file is empty; expected a header line with the column names")
    header = [cell.strip() for cell in rows[0]]
    seen: set[str] = set()
    for name in header:
        if not name:
            raise DatasetError(f"{path}: the header has an empty column name")
        if name in seen:
            raise DatasetError(f"{path}: column {name!r} appears twice in the header")
        seen.add(name)
    body = rows[1:]
    while body and not any(cell.strip() for cell in body[-1]):  # tolerate trailing blank lines
        body.pop()
    for i, row in enumerate(body):
        if len(row) != len(header):
            if len(row) < len(header):
                where = f"column {header[len(row)]!r} has no value"
            else:
                where = "extra values after the last column"
            raise DatasetError(
                f"{path}: line {i + 2} (row {i}) has {len(row)} values but the header has {len(header)} "
                f"columns ({where})"
            )
    return header, body


def _parse_number(text: str, path: Path, column: str, row: int) -> float:
    cell = text.strip()
    try:
        value = float(cell)
    except ValueError:
        raise DatasetError(f"{path}: column {column!r} row {row} (line {row + 2}): {text!r} is not a number") from None
    if not math.isfinite(value):
        raise DatasetError(f"{path}: column {column!r} row {row} (line {row + 2}): {text!r} is not finite (NaN/inf)")
    return value


# ----------------------------------------------------------------------------------------------------
# Writing
# ----------------------------------------------------------------------------------------------------


def write_session(directory: str | Path, session_id: str, columns: Mapping[str, np.ndarray]) -> Path:
    """Writes ``directory/<session_id>.csv`` (see the module docstring for the format).

    ``columns`` maps column names to ``(steps,)`` arrays. ``step`` and ``time_s`` may be left out: they
    are then filled with ``0..T-1`` and ``step / 60``. The columns are checked exactly as
    :func:`load_session` checks a file, so nothing is written that the loader would reject.
    Returns the path written.
    """
    directory = Path(directory)
    _check_session_id(session_id, f"write_session({str(directory)!r})")
    path = directory / f"{session_id}.csv"
    cols = dict(columns)
    length = len(np.asarray(next(iter(cols.values())))) if cols else 0
    cols.setdefault("step", np.arange(length))
    cols.setdefault("time_s", np.arange(length) / SAMPLE_RATE_HZ)
    checked = _check_columns(cols, str(path))
    directory.mkdir(parents=True, exist_ok=True)
    names = list(checked)
    _write_csv(path, names, [_format_column(checked[n], n in _INT_COLUMNS) for n in names])
    return path


def _row_from(entry: IndexRow | Mapping[str, Any], where: str) -> IndexRow:
    if isinstance(entry, IndexRow):
        d = entry.as_dict()
    elif isinstance(entry, Mapping):
        d = dict(entry)
    else:
        raise DatasetError(f"{where}: an index row must be an IndexRow or a mapping, got {type(entry).__name__}")
    needed = ("session_id", "steps", *events.COUNTERS)
    for column in needed:
        if column not in d:
            raise DatasetError(f"{where}: column {column!r} is missing from row {d.get('session_id', '?')!r}")
    extra = sorted(set(d) - set(INDEX_COLUMNS))
    if extra:
        raise DatasetError(f"{where}: column {extra[0]!r} is not an index column; expected {list(INDEX_COLUMNS)}")
    sid = _check_session_id(d["session_id"], where)
    counts = {}
    for column in (*events.COUNTERS, "steps"):
        value = d[column]
        if isinstance(value, bool) or not float(value).is_integer() or float(value) < 0:
            raise DatasetError(f"{where}: column {column!r} of session {sid!r}: {value!r} is not a non-negative integer")
        counts[column] = int(value)
    steps = counts.pop("steps")
    sc = events.score(counts)
    expert = events.is_expert(sc)
    if "score" in d and abs(float(d["score"]) - sc) > _SCORE_TOL:
        raise DatasetError(
            f"{where}: column 'score' of session {sid!r}: {d['score']} but its counters give {sc} (Table 2.2)"
        )
    if "expert" in d and bool(d["expert"]) != expert:
        raise DatasetError(f"{where}: column 'expert' of session {sid!r}: {d['expert']} but its score {sc} gives {expert}")
    return IndexRow(sid, sc, expert, steps, counts)


def write_index(directory: str | Path, rows: Iterable[IndexRow | Mapping[str, Any]]) -> Path:
    """Writes ``directory/index.csv`` from :class:`IndexRow` objects (see :func:`summarize`) or mappings.

    A mapping needs ``session_id``, ``steps`` and the seven counters; ``score`` and ``expert`` are
    computed (Table 2.2, score > -25) and, when given, must agree with the counters.
    """
    directory = Path(directory)
    path = directory / INDEX_FILE
    checked = [_row_from(r, str(path)) for r in rows]
    ids = [r.session_id for r in checked]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DatasetError(f"{path}: column 'session_id': {dup[0]!r} appears more than once")
    directory.mkdir(parents=True, exist_ok=True)
    columns = [
        [r.session_id for r in checked],
        [repr(float(r.score)) for r in checked],
        [str(int(r.expert)) for r in checked],
        [str(r.steps) for r in checked],
        *[[str(int(r.counts[c])) for r in checked] for c in events.COUNTERS],
    ]
    _write_csv(path, INDEX_COLUMNS, columns)
    return path


# ----------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------


def load_session(path: str | Path) -> Session:
    """Reads and checks one session file; the session id is the file stem."""
    path = Path(path)
    header, body = _read_csv(path)
    missing = [c for c in SESSION_COLUMNS if c not in header]
    if missing:
        raise DatasetError(
            f"{path}: column {missing[0]!r} is missing" + (f" (also {missing[1:]})" if len(missing) > 1 else "")
            + f"; a session file needs the columns {list(SESSION_COLUMNS)}"
        )
    _check_session_id(path.stem, str(path))
    raw: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        raw[name] = np.array([_parse_number(row[j], path, name, i) for i, row in enumerate(body)], np.float64)
    return Session(path.stem, _check_columns(raw, str(path)), path)


def _parse_bool(text: str, path: Path, row: int) -> bool:
    word = text.strip().lower()
    if word in ("1", "true", "1.0"):
        return True
    if word in ("0", "false", "0.0"):
        return False
    raise DatasetError(f"{path}: column 'expert' row {row} (line {row + 2}): {text!r} is not 0/1/true/false")


def load_index(path: str | Path) -> dict[str, IndexRow]:
    """Reads ``index.csv`` (exact columns, one row per session) without looking at the session files."""
    path = Path(path)
    header, body = _read_csv(path)
    missing = [c for c in INDEX_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{path}: column {missing[0]!r} is missing; index.csv needs exactly {list(INDEX_COLUMNS)}")
    extra = [c for c in header if c not in INDEX_COLUMNS]
    if extra:
        raise DatasetError(f"{path}: column {extra[0]!r} is not allowed; index.csv has exactly {list(INDEX_COLUMNS)}")
    col = {name: j for j, name in enumerate(header)}
    rows: dict[str, IndexRow] = {}
    for i, cells in enumerate(body):
        sid = _check_session_id(cells[col["session_id"]].strip(), f"{path} row {i}")
        if sid in rows:
            raise DatasetError(f"{path}: column 'session_id' row {i}: {sid!r} appears more than once")
        ints = {}
        for name in ("steps", *events.COUNTERS):
            value = _parse_number(cells[col[name]], path, name, i)
            if value < 0 or not value.is_integer():
                raise DatasetError(f"{path}: column {name!r} row {i} ({sid}): {value} is not a non-negative integer")
            ints[name] = int(value)
        steps = ints.pop("steps")
        sc = _parse_number(cells[col["score"]], path, "score", i)
        rows[sid] = IndexRow(sid, sc, _parse_bool(cells[col["expert"]], path, i), steps, ints)
    if not rows:
        raise DatasetError(f"{path}: column 'session_id' is empty; the index lists no session")
    return rows


def dataset_calibration(data_dir: str | Path) -> str | None:
    """The calibration of the simulated population in ``data_dir`` (from its ``operators.json``; a dataset written
    before calibrations had names: ``uncalibrated``), or ``None`` when the sessions were not simulated here."""
    made = Path(data_dir) / "operators.json"
    if not made.is_file():
        return None
    try:
        meta = json.loads(made.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{made}: not a JSON operator record ({err})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{made}: expected a JSON object (the operator record of `reward make-dataset`)")
    return str(meta.get("calibration", "uncalibrated"))


def load_dataset(directory: str | Path) -> Dataset:
    """Loads ``directory/index.csv`` and every session it lists, and checks that they agree.

    Checked: each listed session file exists and is valid (:func:`load_session`); ``steps`` equals its
    row count; every counter total equals the column sum of the session file; ``score`` equals the
    Table 2.2 score of those totals and ``expert`` equals score > -25; no session file is left out of
    the index.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise DatasetError(f"{directory}: dataset directory not found")
    index_path = directory / INDEX_FILE
    index = load_index(index_path)
    sessions: dict[str, Session] = {}
    for sid, row in index.items():
        session_path = directory / f"{sid}.csv"
        if not session_path.is_file():
            raise DatasetError(f"{index_path}: column 'session_id': {sid!r} is listed but {session_path} does not exist")
        session = load_session(session_path)
        if session.steps != row.steps:
            raise DatasetError(
                f"{index_path}: column 'steps' of {sid!r}: {row.steps}, but {session_path} has {session.steps} rows"
            )
        totals = session.counter_totals()
        for name in events.COUNTERS:
            if totals[name] != row.counts[name]:
                raise DatasetError(
                    f"{index_path}: column {name!r} of {sid!r}: {row.counts[name]}, but the increments in "
                    f"{session_path} (column {name!r}) sum to {totals[name]}"
                )
        expected = events.score(totals)
        if abs(row.score - expected) > _SCORE_TOL:
            raise DatasetError(
                f"{index_path}: column 'score' of {sid!r}: {row.score}, but the totals of {session_path} give "
                f"{expected} (Table 2.2 penalties, floor -100)"
            )
        if row.expert != events.is_expert(expected):
            raise DatasetError(
                f"{index_path}: column 'expert' of {sid!r}: {int(row.expert)}, but score {expected} gives "
                f"{int(events.is_expert(expected))} (expert = score > {events.EXPERT_THRESHOLD})"
            )
        sessions[sid] = session
    unlisted = sorted(p for p in directory.glob("*.csv") if p.name != INDEX_FILE and p.stem not in index)
    if unlisted:
        raise DatasetError(f"{index_path}: column 'session_id' does not list the session file {unlisted[0]}")
    return Dataset(directory, sessions, index)


def split_experts(dataset: Dataset, n_train: int = 5, seed: int = 0) -> ExpertSplit:
    """Draws ``n_train`` training experts at random (seeded); other experts and all novices evaluate.

    Thesis §2.2.5: 7 experts, 5 train the distributions, the remaining trajectories evaluate.
    """
    experts = sorted(dataset.expert_ids)
    if n_train < 1 or n_train > len(experts):
        raise DatasetError(
            f"{dataset.directory / INDEX_FILE}: column 'expert': {len(experts)} expert session(s), but "
            f"n_train={n_train} training experts were asked for (need 1 <= n_train <= number of experts)"
        )
    order = np.random.default_rng(seed).permutation(len(experts))
    train = tuple(sorted(experts[i] for i in order[:n_train]))
    heldout = tuple(sorted(experts[i] for i in order[n_train:]))
    return ExpertSplit(train, heldout, tuple(sorted(dataset.novice_ids)))
