"""Metrics logging (JSONL, CSV, TensorBoard), plots, progress bars and a wall-clock timer.

This is host-side code: the compiled training loop hands its scalar metrics out either between
compiled chunks (``logger.log(step, metrics)``) or from inside ``jit``/``lax.scan`` through an ordered
``jax.debug.callback`` (:meth:`MetricsLogger.log_traced`). A run directory holds

* ``metrics.jsonl``: one JSON object per row, ``{"step": int, "<key>": float, ...}``; the source of truth;
* ``metrics.csv``: the same rows as a table with one column per key seen so far (rewritten from the
  rows whenever a new key appears, so every row has the same columns; a missing value is empty);
* ``tb/``: TensorBoard scalar events written with tensorboardX.

Non-finite values: JSON has no NaN or infinity, so ``metrics.jsonl`` stores NaN as ``null`` and
±infinity as the strings ``"inf"`` / ``"-inf"`` (keeping the sign, which a ``null`` would lose);
:func:`read_metrics` turns them back into floats. The CSV writes ``nan``, ``inf``, ``-inf`` and
TensorBoard receives the float itself.
"""

from __future__ import annotations

import csv as _csv
import io
import json
import math
import numbers
import os
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MetricsLogger",
    "read_metrics",
    "plot_metrics",
    "figure_problems",
    "progress",
    "PhaseLines",
    "format_metrics",
    "Timer",
    "NO_PROGRESS_ENV",
]

NO_PROGRESS_ENV = "JAXPRIOR_NO_PROGRESS"
JSONL_NAME = "metrics.jsonl"
CSV_NAME = "metrics.csv"
TB_DIR = "tb"


# --------------------------------------------------------------------------------------------------
# Value conversion
# --------------------------------------------------------------------------------------------------


def _to_float(key: str, value: Any) -> float:
    """A Python float from a number, numpy scalar or 0-d / 1-element (jax) array."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, numbers.Real):
        return float(value)
    try:
        arr = np.asarray(value)
    except Exception as e:  # an object numpy cannot view as an array
        raise TypeError(f"metric {key!r}: expected a number or scalar array, got {type(value).__name__}") from e
    if arr.dtype.kind not in "biuf":
        raise TypeError(f"metric {key!r}: expected a real number, got dtype {arr.dtype} ({value!r})")
    if arr.size != 1:
        raise ValueError(f"metric {key!r} must be a scalar (0-d or 1-element array), got shape {arr.shape}")
    return float(arr.reshape(()))


def _to_step(step: Any) -> int:
    if isinstance(step, bool):
        raise TypeError(f"log: step must be an int, got bool {step!r}")
    if isinstance(step, numbers.Integral):
        return int(step)
    arr = np.asarray(step)
    if arr.dtype.kind not in "iu" or arr.size != 1:
        raise TypeError(f"log: step must be an int or integer scalar array, got {type(step).__name__} {arr.dtype} shape {arr.shape}")
    return int(arr.reshape(()))


def _encode(value: float) -> float | str | None:
    """JSON-safe form of a float: NaN -> null, ±inf -> "inf"/"-inf" (see module docstring)."""
    if math.isnan(value):
        return None
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def _decode(value: Any) -> float:
    if value is None:
        return math.nan
    if isinstance(value, str):
        return float(value)  # "inf", "-inf", "nan"
    return float(value)


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, int):
        return str(value)
    return repr(float(value))  # shortest round-tripping repr; nan/inf as 'nan'/'inf'


# --------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------


def _read_jsonl(path: Path) -> tuple[list[dict], bool]:
    """Rows of a metrics JSONL file and whether the file was clean.

    A last line without its newline that fails to parse is what a crash mid-write leaves behind;
    it is skipped (and reported as not clean). Any other malformed line raises ValueError.
    """
    text = path.read_text()
    lines = text.split("\n")
    clean = text == "" or text.endswith("\n")
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            raw = json.loads(line)
        except json.JSONDecodeError as e:
            if i == len(lines) - 1 and not text.endswith("\n"):
                clean = False
                continue
            raise ValueError(f"{path}:{i + 1}: malformed metrics row ({e}): {line[:200]!r}") from e
        if not isinstance(raw, dict) or "step" not in raw:
            raise ValueError(f"{path}:{i + 1}: expected an object with a 'step' key, got {line[:200]!r}")
        row = {"step": int(raw["step"])}
        for k, v in raw.items():
            if k != "step":
                row[k] = _decode(v)
        rows.append(row)
    return rows, clean


def _read_csv(path: Path) -> list[dict]:
    rows = []
    with open(path, newline="") as fh:
        for rec in _csv.DictReader(fh):
            if not rec.get("step"):
                continue
            row = {"step": int(float(rec["step"]))}
            for k, v in rec.items():
                if k != "step" and k is not None and v not in (None, ""):
                    row[k] = float(v)
            rows.append(row)
    return rows


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """Rows of a ``metrics.jsonl`` file (or of a run directory holding one).

    Each row is ``{"step": int, key: float, ...}``; NaN/±inf are restored from their JSON encoding.
    """
    path = Path(path)
    if path.is_dir():
        path = path / JSONL_NAME
    if not path.exists():
        raise FileNotFoundError(f"read_metrics: no metrics file at {path}")
    rows, _ = _read_jsonl(path)
    return rows


def _columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    cols = ["step"]
    seen = {"step"}
    for row in rows:
        for k in row:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


# --------------------------------------------------------------------------------------------------
# Logger
# --------------------------------------------------------------------------------------------------


class MetricsLogger:
    """Append scalar metrics to ``run_dir/metrics.jsonl``, ``run_dir/metrics.csv`` and ``run_dir/tb/``.

    Args:
      run_dir: directory of the run (created if missing).
      jsonl, csv, tensorboard: which sinks to write.
      tb_step_key: a row key whose value is the TensorBoard x-axis (``"env_steps"``: a run's scalars against the
        env steps it took, as its plots are); rows without it, and ``None``, use ``step``.
      resume_step: for a resumed run, the step of the checkpoint it restarts from. Existing rows with
        ``step > resume_step`` are dropped from the JSONL and CSV files on open, rows with
        ``step <= resume_step`` are kept, so re-running the lost steps does not duplicate rows.
        TensorBoard event files cannot be edited in place: the new writer records a purge marker
        at ``resume_step + 1`` (tensorboardX ``purge_step``), which makes TensorBoard discard the older
        events from that step on. With ``resume_step=None`` an existing run directory is appended to.

    With ``jsonl=True`` the JSONL file is the source of the rows (the CSV is rebuilt from it); with
    ``jsonl=False`` the rows are kept in memory (and read back from an existing CSV on open).
    Rows are flushed to disk at every :meth:`log`, so a crashed run keeps what it logged.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        *,
        jsonl: bool = True,
        csv: bool = True,
        tensorboard: bool = True,
        resume_step: int | None = None,
        tb_step_key: str | None = None,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.jsonl_path = self.run_dir / JSONL_NAME
        self.csv_path = self.run_dir / CSV_NAME
        self.tb_dir = self.run_dir / TB_DIR
        self._use_jsonl, self._use_csv, self._use_tb = bool(jsonl), bool(csv), bool(tensorboard)
        if resume_step is not None:
            resume_step = _to_step(resume_step)
        self.resume_step = resume_step
        self._lock = threading.Lock()
        self._closed = False
        self._jsonl_fh = None
        self._csv_fh = None
        self._tb = None

        rows: list[dict] = []
        jsonl_dirty = False
        if self._use_jsonl and self.jsonl_path.exists():
            rows, clean = _read_jsonl(self.jsonl_path)
            jsonl_dirty = not clean
        elif not self._use_jsonl and self._use_csv and self.csv_path.exists():
            rows = _read_csv(self.csv_path)
        if resume_step is not None:
            kept = [r for r in rows if r["step"] <= resume_step]
            jsonl_dirty = jsonl_dirty or len(kept) != len(rows)
            rows = kept
        self._cols = _columns(rows)
        self._mem_rows = rows if (not self._use_jsonl and self._use_csv) else None

        if self._use_jsonl:
            if jsonl_dirty:
                self._atomic_write(self.jsonl_path, "".join(self._jsonl_line(r) for r in rows))
            self._jsonl_fh = open(self.jsonl_path, "a")
        if self._use_csv:
            self._write_csv(rows)  # rebuilt on open so its columns match the kept rows
            self._csv_fh = open(self.csv_path, "a", newline="")
        self.tb_step_key = tb_step_key
        if self._use_tb:
            from tensorboardX import SummaryWriter  # imported lazily: only runs that want TB pay for it

            purge = resume_step + 1 if resume_step is not None else None
            if purge is not None and tb_step_key is not None:  # the purge marker in the x-axis' own unit
                kept_x = [r[tb_step_key] for r in rows if tb_step_key in r]
                purge = int(kept_x[-1]) + 1 if kept_x else 0
            self._tb = SummaryWriter(logdir=str(self.tb_dir), purge_step=purge, flush_secs=30)

    # -- file helpers -------------------------------------------------------------------------------

    @staticmethod
    def _jsonl_line(row: Mapping[str, Any]) -> str:
        enc = {"step": int(row["step"])}
        enc.update({k: _encode(v) for k, v in row.items() if k != "step"})
        return json.dumps(enc, allow_nan=False) + "\n"

    @staticmethod
    def _atomic_write(path: Path, text: str) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)

    def _csv_text(self, rows: Iterable[Mapping[str, Any]]) -> str:
        lines = [self._csv_row_text({c: c for c in self._cols}, header=True)]
        lines += [self._csv_row_text(r) for r in rows]
        return "".join(lines)

    def _csv_row_text(self, row: Mapping[str, Any], header: bool = False) -> str:
        buf = io.StringIO()
        cells = [str(row[c]) for c in self._cols] if header else [_csv_cell(row.get(c)) for c in self._cols]
        _csv.writer(buf, lineterminator="\n").writerow(cells)
        return buf.getvalue()

    def _write_csv(self, rows: Iterable[Mapping[str, Any]]) -> None:
        if self._csv_fh is not None:
            self._csv_fh.close()
            self._csv_fh = None
        self._atomic_write(self.csv_path, self._csv_text(rows))

    # -- public API ---------------------------------------------------------------------------------

    @property
    def columns(self) -> list[str]:
        """CSV columns so far: ``step`` then every key in order of first appearance."""
        return list(self._cols)

    def log(self, step: int, metrics: Mapping[str, Any]) -> dict:
        """Append one row ``{"step": step, **metrics}`` to every enabled sink; returns the row.

        Values may be Python numbers, numpy scalars or 0-d / 1-element (jax) arrays; they are
        converted to Python floats. A key named ``step`` is rejected (it is the row's index).
        """
        if self._closed:
            raise RuntimeError(f"MetricsLogger({self.run_dir}) is closed")
        if not isinstance(metrics, Mapping):
            raise TypeError(f"log: metrics must be a mapping of name -> scalar, got {type(metrics).__name__}")
        step = _to_step(step)
        row: dict[str, Any] = {"step": step}
        for k, v in metrics.items():
            if not isinstance(k, str):
                raise TypeError(f"log: metric names must be strings, got {k!r}")
            if k == "step":
                raise ValueError("log: 'step' is reserved for the row index; rename the metric")
            row[k] = _to_float(k, v)
        with self._lock:
            if self._jsonl_fh is not None:
                self._jsonl_fh.write(self._jsonl_line(row))
                self._jsonl_fh.flush()
            if self._mem_rows is not None:
                self._mem_rows.append(row)
            if self._use_csv:
                new = [k for k in row if k not in self._cols]
                if new:
                    self._cols.extend(new)
                    source = self._mem_rows if self._mem_rows is not None else _read_jsonl(self.jsonl_path)[0]
                    self._write_csv(source)
                    self._csv_fh = open(self.csv_path, "a", newline="")
                else:
                    self._csv_fh.write(self._csv_row_text(row))
                    self._csv_fh.flush()
            else:
                self._cols.extend(k for k in row if k not in self._cols)
            if self._tb is not None:
                x = int(row[self.tb_step_key]) if self.tb_step_key in row else step
                for k, v in row.items():
                    if k != "step":
                        self._tb.add_scalar(k, v, global_step=x)
        return row

    def log_traced(self, step: Any, metrics: Mapping[str, Any]) -> None:
        """Log from inside ``jit`` / ``lax.scan`` via an ordered ``jax.debug.callback``.

        ``step`` and the metric values may be tracers (scalars). Rows arrive in program order. Not
        for use under ``vmap`` (a batched metric is not a scalar): reduce over the batch first. Call
        ``jax.effects_barrier()`` before reading the files if the computation may still be running.
        """
        import jax

        jax.debug.callback(self._log_host, step, dict(metrics), ordered=True)

    def _log_host(self, step: Any, metrics: Mapping[str, Any]) -> None:
        self.log(step, metrics)

    def flush(self) -> None:
        """Flush every sink (JSONL/CSV are already flushed at each row; this flushes TensorBoard)."""
        with self._lock:
            for fh in (self._jsonl_fh, self._csv_fh):
                if fh is not None:
                    fh.flush()
            if self._tb is not None:
                self._tb.flush()

    def close(self) -> None:
        """Flush and close every sink; further :meth:`log` calls raise. Safe to call twice."""
        if self._closed:
            return
        with self._lock:
            for fh in (self._jsonl_fh, self._csv_fh):
                if fh is not None:
                    fh.close()
            self._jsonl_fh = self._csv_fh = None
            if self._tb is not None:
                self._tb.close()
                self._tb = None
            self._closed = True

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# --------------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------------


def plot_metrics(
    rows_or_path: Sequence[Mapping[str, Any]] | str | os.PathLike,
    keys: Sequence[str] | str,
    out_png: str | os.PathLike,
    *,
    title: str | None = None,
    x: str | None = None,
    xlabel: str | None = None,
) -> Path:
    """Plot each metric in ``keys`` against ``x`` in its own subplot and save a PNG; returns its path.

    ``rows_or_path`` is a list of rows (as :func:`read_metrics` returns) or a JSONL file / run
    directory. Rows lacking ``x`` or the key are skipped for that key; NaN values leave gaps. Uses
    matplotlib's Agg canvas directly (no pyplot, no display, no global backend change).
    ``x`` defaults to ``env_steps`` when every row has it (a run's curve against the env steps it took), else
    ``step``; the axis is labelled ``xlabel`` (default: ``env steps`` / ``step``), with integer ticks when
    every ``x`` is an integer (no "epoch 2.5").
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if isinstance(rows_or_path, (str, os.PathLike)):
        rows = read_metrics(rows_or_path)
    else:
        rows = list(rows_or_path)
    if isinstance(keys, str):
        keys = [keys]
    keys = list(keys)
    if not keys:
        raise ValueError("plot_metrics: keys must name at least one metric")
    if x is None:
        x = "env_steps" if rows and all("env_steps" in r for r in rows) else "step"
    available = [c for c in _columns(rows) if c != x]
    series = {}
    for key in keys:
        pts = [(float(r[x]), float(r[key])) for r in rows if x in r and key in r]
        if not pts:
            raise ValueError(
                f"plot_metrics: no rows have both {x!r} and {key!r}; available keys: {', '.join(available) or '(none)'}"
            )
        series[key] = pts

    fig = Figure(figsize=(7.0, 1.2 + 2.0 * len(keys)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(keys), 1, sharex=True, squeeze=False)[:, 0]
    for ax, key in zip(axes, keys):
        xs, ys = zip(*series[key])
        ax.plot(xs, ys, lw=1.2, marker="." if len(xs) < 50 else None)
        ax.set_ylabel(key)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(xlabel or {"env_steps": "env steps"}.get(x, x))
    if all(float(px).is_integer() for pts in series.values() for px, _ in pts):
        from matplotlib.ticker import MaxNLocator

        axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    if title:
        fig.suptitle(title)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, format="png")
    return out


def figure_problems(fig: Any) -> list[str]:
    """What a matplotlib figure leaves unsaid about what it draws, read from its artist tree (not pixels); empty
    when it says everything. For each panel (an Axes that is not a colour bar):

    * it draws something (a line with points, a scatter, a bar, a band, an image, or text in an axes that
      says why it is empty): no empty axes;
    * it has a title or the figure has one, and both axes are labelled (a heat map's tick labels count);
    * with more than one line / scatter / band, a legend names every one of them (a dashed threshold line
      or a shaded band nobody explains is a problem), and every legend entry names something drawn.
    """
    from matplotlib.collections import Collection, PolyCollection
    from matplotlib.image import AxesImage
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    problems = []
    suptitle = fig._suptitle.get_text() if getattr(fig, "_suptitle", None) is not None else ""
    colorbars = {id(ax) for ax in fig.axes if getattr(ax, "_colorbar", None) is not None
                 or ax.get_label() == "<colorbar>"}
    for i, ax in enumerate(fig.axes):
        if id(ax) in colorbars or not ax.get_visible():
            continue
        name = ax.get_title() or suptitle or f"panel {i + 1}"
        lines = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 0]
        collections = [c for c in ax.collections if isinstance(c, Collection)
                       and (len(c.get_offsets()) > 0 if not isinstance(c, PolyCollection) else len(c.get_paths()) > 0)]
        bars = [b for b in ax.patches if isinstance(b, Rectangle) and np.isfinite(b.get_height()) and b.get_height() != 0]
        images = [im for im in ax.get_images() if isinstance(im, AxesImage)]
        notes = [t for t in ax.texts if t.get_text().strip()]
        if not (lines or collections or bars or images or notes):
            problems.append(f"{name!r}: draws nothing")
            continue
        if not ax.axison:
            continue  # no axes to label: a dendrogram beside a heat map, a panel saying why it has nothing to draw
        if not (ax.get_title() or suptitle):
            problems.append(f"panel {i + 1}: no title")
        ticks = lambda labels: any(t.get_text().strip() for t in labels)
        shared = ax.get_shared_x_axes().get_siblings(ax)  # stacked panels: the bottom one names the shared axis
        if not any(a.get_xlabel() for a in shared) and not (images and ticks(ax.get_xticklabels())):
            problems.append(f"{name!r}: no x-axis label")
        if not ax.get_ylabel() and not (images and ticks(ax.get_yticklabels())):
            problems.append(f"{name!r}: no y-axis label")
        drawn = lines + collections + ([bars[0]] if bars else [])
        legend = ax.get_legend()
        figure_legends = list(getattr(fig, "legends", []))
        if legend is None and figure_legends:  # one legend for every panel
            legend = figure_legends[0]
        if len(drawn) > 1 or legend is not None:
            entries = {t.get_text() for t in legend.get_texts()} if ax.get_legend() is not None else set()
            containers = [str(c.get_label()) for c in ax.containers]  # ax.bar labels its container, not its bars
            labelled = {str(a.get_label()) for a in lines + collections + bars} | set(containers)
            bars_named = any(not label.startswith("_") for label in containers)
            def colour(a):  # an unnamed piece in the colour of a named one is that one (a bar chart's segments)
                from matplotlib.colors import to_hex

                try:
                    c = a.get_color() if isinstance(a, Line2D) else a.get_facecolor()
                    c = c[0] if np.ndim(c) == 2 and len(c) else c
                    return to_hex(c, keep_alpha=False)
                except (ValueError, TypeError, IndexError):
                    return None

            named_colours = {colour(a) for a in lines + collections if not str(a.get_label()).startswith("_")}
            unnamed = [type(a).__name__ for a in lines + collections + ([bars[0]] if bars else [])
                       if str(a.get_label()).startswith("_")
                       and not (isinstance(a, Rectangle) and bars_named)
                       and not (colour(a) is not None and colour(a) in named_colours)]
            if unnamed:
                problems.append(f"{name!r}: {len(unnamed)} drawn element(s) not named in a legend ({', '.join(unnamed)})")
            elif legend is None:
                problems.append(f"{name!r}: {len(drawn)} elements drawn and no legend")
            missing = sorted(entries - labelled)
            if missing:
                problems.append(f"{name!r}: legend entries that name nothing drawn: {missing}")
    if not fig.axes:
        problems.append("the figure has no axes")
    return problems


# --------------------------------------------------------------------------------------------------
# Progress and timing
# --------------------------------------------------------------------------------------------------


def _progress_disabled_by_env() -> bool:
    return os.environ.get(NO_PROGRESS_ENV, "").strip().lower() in ("1", "true", "yes", "on")


#: The most often a :class:`PhaseLines` prints a count between its first and its last (seconds).
PHASE_LINE_INTERVAL_S = 30.0


class PhaseLines:
    """What :func:`progress` gives instead of a bar when its output is not a terminal (a log file, ``make demo
    > log``, CI): one line per phase, so a long wait is never silent.

    Prints ``DESC: compiling, then N UNITs`` when made (the first chunk of every loop here compiles its
    program), ``DESC: n/N UNITs after T s (metrics)`` after the first update (when compilation is over) and
    then at most every :data:`PHASE_LINE_INTERVAL_S` seconds, and ``DESC: done, n/N UNITs in T s (metrics)``
    on :meth:`close`. Offers the part of tqdm's interface the loops use (``update``, ``set_postfix_str``,
    ``close``, ``reset``, ``refresh``, ``n``, ``total``); ``disable`` is true, since no bar is shown.
    """

    disable = True

    def __init__(self, total: int | None, *, desc: str, unit: str, file: Any, initial: int = 0,
                 interval: float | None = None) -> None:
        self.total, self.desc, self.unit, self.file = total, desc, unit, file
        self.interval = PHASE_LINE_INTERVAL_S if interval is None else interval
        self.n = self.initial = self.last_print_n = initial
        self.postfix = ""
        self._t0 = time.perf_counter()
        self._last = None  # when the last count line was printed (None: not yet)
        self._pending = False  # an update not printed yet, waiting for its metrics (set_postfix_str)
        self._closed = False
        of = f"{total:,} {unit}s" if total is not None else f"{unit}s"
        start = f", from {initial:,}" if initial else ""
        self._print(f"compiling, then {of}{start} (one line per phase: output is not a terminal)")

    def _print(self, text: str) -> None:
        print(f"{self.desc}: {text}", file=self.file, flush=True)

    def _count(self) -> str:
        of = f"/{self.total:,}" if self.total is not None else ""
        return f"{self.n:,}{of} {self.unit}s"

    def _print_count(self) -> None:
        now = time.perf_counter()
        metrics = f" ({self.postfix})" if self.postfix else ""
        self._print(f"{self._count()} after {now - self._t0:.0f} s{metrics}")
        self._last, self._pending, self.last_print_n = now, False, self.n

    def update(self, n: int = 1) -> None:
        if not n:
            return
        self.n += n
        if self.total is not None and self.n >= self.total:
            return  # the last count is :meth:`close`'s line
        if self._last is not None and time.perf_counter() - self._last < self.interval:
            return
        if self.postfix:  # the loop sets this update's metrics next: print them with it
            self._pending = True
        else:
            self._print_count()

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)
        if self._pending:
            self._print_count()

    def reset(self, total: int | None = None) -> None:
        self.n = 0
        if total is not None:
            self.total = total

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        metrics = f" ({self.postfix})" if self.postfix else ""
        self._print(f"done, {self._count()} in {time.perf_counter() - self._t0:.0f} s{metrics}")

    def __enter__(self) -> "PhaseLines":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _is_terminal(file: Any) -> bool:
    try:
        return bool(file.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress(total: int | None, *, desc: str, unit: str = "step", disable: bool | None = None, **tqdm_kwargs: Any):
    """A tqdm progress bar showing count, rate and ETA.

    Counts are printed with SI prefixes (``1.20M/5.00M``) when ``total >= 100_000``, as plain
    integers otherwise (pass ``unit_scale`` to choose).

    ``disable=None``: off when the environment variable ``JAXPRIOR_NO_PROGRESS`` is ``1`` (or
    true/yes/on); otherwise a bar on a terminal and, when the output (``file``, default stderr) is not one,
    a :class:`PhaseLines` printing one line per phase instead of a bar. ``disable=True`` shows nothing,
    ``disable=False`` forces the bar. Extra keyword arguments go to ``tqdm.tqdm`` (e.g. ``file``).
    Use :func:`format_metrics` with ``bar.set_postfix_str`` to show the latest metrics.
    """
    import sys

    from tqdm import tqdm

    if disable is None and _progress_disabled_by_env():
        disable = True
    if disable is None:
        file = tqdm_kwargs.get("file") or sys.stderr
        if not _is_terminal(file):
            return PhaseLines(total, desc=desc, unit=unit, file=file, initial=int(tqdm_kwargs.get("initial", 0)))
    big = total is not None and total >= 100_000
    opts = dict(total=total, desc=desc, unit=unit, disable=disable, unit_scale=big, dynamic_ncols=True)
    opts.update(tqdm_kwargs)
    return tqdm(**opts)


def format_metrics(metrics: Mapping[str, Any], keys: Sequence[str] | None = None, *, precision: int = 4) -> str:
    """Short ``"key=value key=value"`` string (``precision`` significant digits) for a bar postfix.

    ``keys`` selects and orders the metrics; keys absent from ``metrics`` are skipped (early in a
    run some metrics do not exist yet). Values convert like :meth:`MetricsLogger.log`.
    """
    names = list(metrics) if keys is None else [k for k in keys if k in metrics]
    return " ".join(f"{k}={_to_float(k, metrics[k]):.{precision}g}" for k in names)


class Timer:
    """Wall-clock timer (``time.perf_counter``) for benchmarks.

    ``with Timer() as t: ...`` then ``t.elapsed`` (seconds). Inside the block, ``t.elapsed`` is the
    time so far. JAX dispatches asynchronously: end the timed block with ``jax.block_until_ready``
    on the result, or the timer measures only the dispatch.
    """

    def __init__(self) -> None:
        self._start: float | None = None
        self._stop: float | None = None

    def __enter__(self) -> Timer:
        self._start = time.perf_counter()
        self._stop = None
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop = time.perf_counter()

    @property
    def elapsed(self) -> float:
        """Seconds between entering and leaving the block (so far, if still inside; 0 before)."""
        if self._start is None:
            return 0.0
        end = self._stop if self._stop is not None else time.perf_counter()
        return end - self._start

    def __repr__(self) -> str:
        return f"Timer(elapsed={self.elapsed:.6f}s)"
