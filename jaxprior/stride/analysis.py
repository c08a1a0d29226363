"""Skill analysis of a trained STRIDE curriculum (thesis §4.6.2-4.6.3, Fig. 4.3 and Fig. 4.6).

* :func:`reuse_matrix` — the skill-reuse matrix of Fig. 4.6: row ``i`` = the behaviour being executed,
  column ``j`` = the slice (behaviour) whose skills it routes through; entries are mean composer weights
  w_{i←j}, row-normalised.
* :func:`gini` — row-wise Gini coefficients ("sparse mixtures", §4.6.2: mean 0.76 / 0.74 in the thesis).
* :func:`reuse_gini` — the Gini figures of a reuse matrix: primary, row ``i`` over the slots that exist when
  behaviour ``i`` is learned (columns ``<= i``); beside it the row over all columns, which counts the
  not-yet-existing slots ``> i`` as zeros and so is inflated (a root row of ``n`` columns: ``(n − 1)/n``).
* :func:`final_composer_table` — forgetting that STRIDE's design does not rule out: each behaviour through
  the final policy (final composer over all slots) beside its figure at the end of its own training.
* :func:`cluster_rows` — hierarchical clustering of the rows (average linkage), "consistent clusters".
* :func:`skill_trace` / :func:`trace_segments` — the per-step codeword sequence of one world
  ("run straight → left-turn → run straight", §4.6.3), from :meth:`jaxprior.stride.policy.StridePolicy.policy_trace`.
* :func:`usage_over_training` — how often each codeword / slice was selected between snapshots of the
  codebook's cumulative ``usage`` counter.
* :func:`speedup_table` / :func:`plot_speedup` — Fig. 4.5's epochs ratios of the baselines to STRIDE;
  :func:`plot_forgetting` — the style of earlier behaviours after each later one;
  :func:`reuse_summary` — the reuse matrices, Gini coefficients and clustering order of a curriculum;
  :func:`plot_training_curves` — the success-test inputs per PPO iteration.
* CSV writers and PNG plots (matplotlib ``Figure`` on the Agg canvas: no pyplot, no global backend change).

Conventions
-----------
Slices are 0-based (slice ``j`` holds behaviour ``j + 1``'s codes), as in :mod:`jaxprior.stride.policy`.
The Gini coefficient is the plain (uncorrected) one, ``G(x) = Σ_i Σ_j |x_i − x_j| / (2 n Σ_i x_i)`` for a
non-negative vector of length ``n``: 0 for a uniform vector, ``(n − 1)/n`` for a one-hot vector (the
maximum for that ``n``), and 0 for the all-zero vector by definition. The thesis does not state its
convention; with ``n`` columns the bias-corrected variant ``G · n/(n − 1)`` (one-hot → 1) is
``gini(x, corrected=True)``.
"""

from __future__ import annotations

import csv
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any, Optional, Union

import numpy as np

__all__ = [
    "reuse_matrix",
    "gini",
    "reuse_gini",
    "final_composer_table",
    "cluster_rows",
    "skill_trace",
    "trace_segments",
    "usage_over_training",
    "write_matrix_csv",
    "write_records_csv",
    "write_usage_csv",
    "figure",
    "plot_reuse_matrix",
    "plot_skill_trace",
    "plot_usage",
    "speedup_table",
    "plot_speedup",
    "plot_forgetting",
    "reuse_summary",
    "plot_training_curves",
]

Names = Union[None, Sequence[str], Mapping[int, str]]


# ----------------------------------------------------------------------------------------------------
# Reuse matrix, Gini, clustering (§4.6.2, Fig. 4.6)
# ----------------------------------------------------------------------------------------------------


def reuse_matrix(
    weights_per_behaviour: Union[Sequence[Any], Mapping[str, Any]],
    *,
    num_slices: Optional[int] = None,
    include_current: bool = True,
) -> np.ndarray:
    """Row-normalised mean gating weights w_{i←j} (Fig. 4.6).

    Args:
      weights_per_behaviour: element ``i`` (or the ``i``-th value of a mapping, in its order) holds the
        composer weights recorded while executing behaviour ``i + 1``: an array ``(..., m_i)`` (any
        leading dims, e.g. ``(T,)`` or ``(T, B)``; ``policy_trace(...)["weights"]``). One-hot rows of the
        selected slice (``policy_trace(...)["slice"]``) give a code-selection reuse matrix instead.
      num_slices: number of columns; default the largest ``m_i``. Narrower inputs are zero-padded.
      include_current: ``True`` keeps every column; ``False`` keeps only the *earlier* behaviours
        ``j < i`` (Fig. 4.6's columns: the frozen slices) before normalising, so the root row is all zero.

    Returns:
      ``(n_behaviours, num_slices)`` float64 array; each row sums to 1 (rows with no weight stay zero).
    """
    if isinstance(weights_per_behaviour, Mapping):
        items = list(weights_per_behaviour.values())
    else:
        items = list(weights_per_behaviour)
    if not items:
        raise ValueError("reuse_matrix: expected weights for at least one behaviour, got none")
    means = []
    for i, w in enumerate(items):
        w = np.asarray(w, np.float64)
        if w.ndim < 1 or w.shape[-1] < 1 or w.size == 0:
            raise ValueError(
                f"reuse_matrix: weights of behaviour {i} must have shape (..., m) with m >= 1 and data, got {w.shape}"
            )
        if not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(f"reuse_matrix: weights of behaviour {i} must be finite and non-negative")
        means.append(w.reshape(-1, w.shape[-1]).mean(axis=0))
    width = max(m.shape[0] for m in means) if num_slices is None else int(num_slices)
    if width < 1:
        raise ValueError(f"reuse_matrix: num_slices must be >= 1, got {num_slices}")
    out = np.zeros((len(means), width))
    for i, m in enumerate(means):
        if m.shape[0] > width and m[width:].any():
            raise ValueError(
                f"reuse_matrix: behaviour {i} has non-zero weight on slot {width} or later, but num_slices={width}"
            )
        row = np.zeros(width)
        row[: min(width, m.shape[0])] = m[:width]
        if not include_current:
            row[i:] = 0.0
        total = row.sum()
        out[i] = row / total if total > 0 else 0.0
    return out


def gini(x: Any, *, corrected: bool = False) -> Union[float, np.ndarray]:
    """Gini coefficient of a non-negative vector, or of every row of a matrix (convention: module doc).

    Uses the sorted form ``G = 2 Σ_i i·x_(i) / (n Σ x) − (n + 1)/n`` (x sorted ascending, i = 1..n), equal
    to the mean-absolute-difference definition. Returns a float for a vector, ``(rows,)`` for a matrix.
    """
    a = np.asarray(x, np.float64)
    if a.ndim not in (1, 2) or a.shape[-1] < 1:
        raise ValueError(f"gini: expected a vector (n,) or a matrix (rows, n) with n >= 1, got shape {a.shape}")
    if not np.isfinite(a).all() or (a < 0).any():
        raise ValueError("gini: entries must be finite and non-negative")
    rows = a.reshape(-1, a.shape[-1])
    n = rows.shape[1]
    s = np.sort(rows, axis=1)
    total = s.sum(axis=1)
    ranks = np.arange(1, n + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        g = 2.0 * (s * ranks).sum(axis=1) / (n * total) - (n + 1.0) / n
    g = np.where(total > 0, g, 0.0)
    g = np.clip(g, 0.0, None)  # rounding can give -1e-17 for a uniform row
    if corrected:
        g = g * n / (n - 1) if n > 1 else np.zeros_like(g)
    return float(g[0]) if a.ndim == 1 else g


def reuse_gini(matrix: Any, matrix_earlier: Optional[Any] = None) -> dict:
    """The row Gini figures of a reuse matrix whose row ``i`` (0-based) is behaviour ``i + 1``.

    Row ``i`` can only weight the slots that exist while behaviour ``i + 1`` is learned, columns ``0..i``;
    the columns after it are zero by construction. So:

    * ``gini_existing`` (the primary figure): :func:`gini` of ``matrix[i, :i + 1]``. The root row has one
      slot: its Gini is 0 (one weight is not unequal to anything; :func:`gini` of a length-1 vector), it
      says nothing about sparsity and is left out of the mean.
    * ``gini_all_columns``: :func:`gini` of the whole row (what ``reuse.json`` called ``gini`` before
      2026-12-25): the zeros of the missing slots raise it, the root row to ``(n − 1)/n``.
    * with ``matrix_earlier`` (:func:`reuse_matrix` with ``include_current=False``: Fig. 4.6's columns, the
      frozen earlier slots): ``gini_earlier_existing``, row ``i`` over columns ``0..i − 1`` for rows
      ``i >= 1`` (row 1 has one earlier slot: 0).

    Means (``mean_*``) are over rows 2..n (1-based; ``None`` for a one-row matrix); ``mean_gini_all_columns``
    is over every row, as the earlier reports printed it, and ``mean_gini_all_columns_rows2`` over rows 2..n.
    """
    m = np.asarray(matrix, np.float64)
    if m.ndim != 2 or m.shape[0] < 1 or m.shape[1] < m.shape[0]:
        raise ValueError(f"reuse_gini: expected a reuse matrix (rows, cols) with cols >= rows >= 1, got shape {m.shape}")
    n = m.shape[0]
    existing = [float(gini(m[i, : i + 1])) for i in range(n)]
    full = [float(v) for v in np.atleast_1d(gini(m))]

    def mean(xs):
        return float(np.mean(xs)) if len(xs) else None

    out = {
        "gini_existing": existing,
        "mean_gini_existing": mean(existing[1:]),
        "gini_all_columns": full,
        "mean_gini_all_columns": mean(full),
        "mean_gini_all_columns_rows2": mean(full[1:]),
    }
    if matrix_earlier is not None:
        e = np.asarray(matrix_earlier, np.float64)
        if e.shape != m.shape:
            raise ValueError(f"reuse_gini: matrix_earlier must have the shape of matrix {m.shape}, got {e.shape}")
        earlier = [float(gini(e[i, :i])) for i in range(1, n)]
        out["gini_earlier_existing"] = earlier
        out["mean_gini_earlier_existing"] = mean(earlier)
    return out


def final_composer_table(results: Sequence[Mapping[str, Any]], final_evals: Sequence[Mapping[str, float]]) -> list[dict]:
    """One row per behaviour: its figure at the end of its own training (``own_*``: STRIDE's slots ``<= j``
    and its own normaliser — the forgetting table's figure, unchanged afterwards by construction) beside the
    same evaluation of the final policy after the whole curriculum (``final_*``: the last slot's composer over
    all slots, the final normaliser) and the change ``final − own``.

    ``results``: the curriculum's per-behaviour results (``behaviour``, ``index``, ``final_style``,
    ``final_task``); ``final_evals[j]``: ``{"style", "task"}`` of behaviour ``j`` through the final policy.
    """
    if len(results) != len(final_evals):
        raise ValueError(f"final_composer_table: {len(results)} results but {len(final_evals)} evaluations")
    rows = []
    for r, ev in zip(results, final_evals):
        rows.append({
            "behaviour": r["behaviour"], "behaviour_index": int(r["index"]),
            "own_style": float(r["final_style"]), "final_style": float(ev["style"]),
            "style_change": float(ev["style"]) - float(r["final_style"]),
            "own_task": float(r["final_task"]), "final_task": float(ev["task"]),
            "task_change": float(ev["task"]) - float(r["final_task"]),
        })
    return rows


def cluster_rows(
    matrix: Any, *, method: str = "average", metric: str = "euclidean", optimal_ordering: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Hierarchical clustering of the rows (§4.6.2 "consistent clusters"; scipy, average linkage).

    Returns ``(order, linkage)``: ``order`` is a permutation of the row indices that places the leaves
    of the dendrogram side by side; ``linkage`` the ``(rows − 1, 4)`` scipy linkage matrix (empty
    ``(0, 4)`` for a single row).
    """
    from scipy.cluster import hierarchy

    m = np.asarray(matrix, np.float64)
    if m.ndim != 2 or m.shape[0] < 1:
        raise ValueError(f"cluster_rows: expected a matrix (rows, cols) with rows >= 1, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise ValueError("cluster_rows: matrix must be finite")
    if m.shape[0] == 1:
        return np.zeros(1, np.int64), np.zeros((0, 4))
    link = hierarchy.linkage(m, method=method, metric=metric, optimal_ordering=optimal_ordering)
    return np.asarray(hierarchy.leaves_list(link), np.int64), link


# ----------------------------------------------------------------------------------------------------
# Skill trace (§4.6.3, Fig. 4.3)
# ----------------------------------------------------------------------------------------------------


def _code_name(slice_: int, local: int, code: int, names: Names) -> str:
    if isinstance(names, Mapping):
        if code in names:
            return str(names[code])
    elif names is not None and 0 <= slice_ < len(names):
        return f"{names[slice_]}/{local}"
    return f"s{slice_}c{local}"


def skill_trace(trace: Mapping[str, Any], names: Names = None, *, world: int = 0, start_step: int = 0) -> list[dict]:
    """Per-step records of the selected codeword of one world.

    Args:
      trace: ``policy_trace`` output over time: ``code``, ``slice``, ``local_code`` of shape ``(T,)`` or
        ``(T, B)`` (then world ``world`` is taken); ``weights`` ``(T[, B], K)`` if present.
      names: ``None`` (names ``s{slice}c{local}``), a sequence of behaviour names per slice (names
        ``"{behaviour}/{local}"``, e.g. ``"Run/2"``), or a mapping from global code index to a name
        (e.g. ``{3: "turn right"}``; unnamed codes fall back to the default).
      world: world index when the trace has a batch axis.
      start_step: step number of the first record.

    Returns:
      ``[{"step", "slice", "code", "local_code", "code_name", "weight"}]`` with ``weight`` the composer
      weight of the selected code's slice (NaN without ``weights``).
    """
    for key in ("code", "slice", "local_code"):
        if key not in trace:
            raise ValueError(f"skill_trace: trace must hold key {key!r} (a policy_trace output), got keys {sorted(trace)}")
    code = np.asarray(trace["code"])
    slc = np.asarray(trace["slice"])
    local = np.asarray(trace["local_code"])
    if code.ndim not in (1, 2) or slc.shape != code.shape or local.shape != code.shape:
        raise ValueError(
            f"skill_trace: code/slice/local_code must share a shape (T,) or (T, B), got "
            f"{code.shape}, {slc.shape}, {local.shape}"
        )
    weights = np.asarray(trace["weights"], np.float64) if "weights" in trace else None
    if code.ndim == 2:
        if not 0 <= world < code.shape[1]:
            raise ValueError(f"skill_trace: world must be in [0, {code.shape[1]}), got {world}")
        code, slc, local = code[:, world], slc[:, world], local[:, world]
        weights = weights[:, world] if weights is not None else None
    if weights is not None and weights.shape[:1] != code.shape:
        raise ValueError(f"skill_trace: weights must have leading dims like code {code.shape}, got {weights.shape}")
    records = []
    for t in range(code.shape[0]):
        s, c, lc = int(slc[t]), int(code[t]), int(local[t])
        w = float(weights[t, s]) if weights is not None and 0 <= s < weights.shape[-1] else float("nan")
        name = _code_name(s, lc, c, names)
        records.append({"step": start_step + t, "slice": s, "code": c, "local_code": lc, "code_name": name, "weight": w})
    return records


def trace_segments(records: Sequence[Mapping[str, Any]]) -> list[dict]:
    """Runs of one codeword in a :func:`skill_trace`: ``[{"start", "end", "length", "code", "slice",
    "code_name"}]`` with ``end`` exclusive, i.e. the symbolic sequence of §4.6.3."""
    segs: list[dict] = []
    for r in records:
        if segs and segs[-1]["code"] == r["code"] and segs[-1]["end"] == r["step"]:
            segs[-1]["end"] = r["step"] + 1
            segs[-1]["length"] += 1
        else:
            segs.append({
                "start": r["step"], "end": r["step"] + 1, "length": 1,
                "code": r["code"], "slice": r["slice"], "code_name": r["code_name"],
            })
    return segs


# ----------------------------------------------------------------------------------------------------
# Codeword usage over training
# ----------------------------------------------------------------------------------------------------


def usage_over_training(
    steps: Sequence[int],
    usage: Any,
    *,
    slice_ids: Optional[Any] = None,
    cumulative: bool = True,
) -> dict:
    """Selection frequency of every code (and slice) between snapshots of the codebook.

    Args:
      steps: ``(S,)`` training step (env steps or PPO iterations) of each snapshot, increasing.
      usage: ``(S, C)`` per-code counts at each snapshot: the cumulative ``usage`` counter of the
        codebook (``cumulative=True``; the first snapshot counts from zero) or counts per interval.
      slice_ids: optional ``(C,)`` slice of every code (``-1`` = unallocated), e.g.
        ``codebook_from_params(params["codebook"], cfg).slice_id``, to also aggregate per slice.

    Returns:
      ``{"steps": (S,), "counts": (S, C), "fraction": (S, C)}`` (fractions of the selections in each
      interval; a row without selections is zero) plus ``"slice_fraction": (S, num_slices)`` when
      ``slice_ids`` is given.
    """
    steps = np.asarray(steps)
    u = np.asarray(usage, np.float64)
    if u.ndim != 2 or steps.shape != (u.shape[0],):
        raise ValueError(f"usage_over_training: usage must be (S, C) with steps (S,), got {u.shape} and {steps.shape}")
    if u.shape[0] > 1 and (np.diff(steps) <= 0).any():
        raise ValueError("usage_over_training: steps must be strictly increasing")
    counts = np.diff(u, axis=0, prepend=np.zeros((1, u.shape[1]))) if cumulative else u
    if (counts < 0).any():
        raise ValueError("usage_over_training: counts went down between snapshots (is usage really cumulative?)")
    tot = counts.sum(axis=1, keepdims=True)
    frac = np.divide(counts, tot, out=np.zeros_like(counts), where=tot > 0)
    out = {"steps": steps, "counts": counts, "fraction": frac}
    if slice_ids is not None:
        sid = np.asarray(slice_ids).astype(np.int64)
        if sid.shape != (u.shape[1],):
            raise ValueError(f"usage_over_training: slice_ids must have shape ({u.shape[1]},), got {sid.shape}")
        n = int(sid.max()) + 1 if (sid >= 0).any() else 0
        per_slice = [frac[:, sid == j].sum(axis=1) for j in range(n)]
        out["slice_fraction"] = np.stack(per_slice, axis=1) if n else np.zeros((len(steps), 0))
    return out


# ----------------------------------------------------------------------------------------------------
# CSV
# ----------------------------------------------------------------------------------------------------


def _path(path: Union[str, os.PathLike]) -> pathlib.Path:
    p = pathlib.Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    return p


def _labels(names: Optional[Sequence[str]], n: int, prefix: str, what: str) -> list[str]:
    if names is None:
        return [f"{prefix}{i}" for i in range(n)]
    names = [str(x) for x in names]
    if len(names) != n:
        raise ValueError(f"{what}: expected {n} names, got {len(names)}")
    return names


def write_matrix_csv(
    path: Union[str, os.PathLike],
    matrix: Any,
    row_names: Optional[Sequence[str]] = None,
    col_names: Optional[Sequence[str]] = None,
) -> pathlib.Path:
    """A labelled matrix (e.g. :func:`reuse_matrix`) as CSV: header ``behaviour, <col names>``."""
    m = np.asarray(matrix, np.float64)
    if m.ndim != 2:
        raise ValueError(f"write_matrix_csv: expected a matrix, got shape {m.shape}")
    rows = _labels(row_names, m.shape[0], "behaviour_", "write_matrix_csv rows")
    cols = _labels(col_names, m.shape[1], "slice_", "write_matrix_csv columns")
    p = _path(path)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["behaviour", *cols])
        for name, row in zip(rows, m):
            w.writerow([name, *(repr(float(v)) for v in row)])
    return p


def write_records_csv(path: Union[str, os.PathLike], records: Sequence[Mapping[str, Any]]) -> pathlib.Path:
    """Records (:func:`skill_trace`, :func:`trace_segments`) as CSV, columns in the first record's order."""
    if not records:
        raise ValueError("write_records_csv: expected at least one record, got none")
    cols = list(records[0])
    p = _path(path)
    with p.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in records:
            w.writerow({k: r[k] for k in cols})
    return p


def write_usage_csv(
    path: Union[str, os.PathLike], usage: Mapping[str, Any], *, by: str = "code", names: Optional[Sequence[str]] = None
) -> pathlib.Path:
    """:func:`usage_over_training` fractions as CSV: ``step`` then one column per code (``by='code'``) or
    per slice (``by='slice'``)."""
    key = {"code": "fraction", "slice": "slice_fraction"}.get(by)
    if key is None:
        raise ValueError(f"write_usage_csv: by must be 'code' or 'slice', got {by!r}")
    if key not in usage:
        raise ValueError(f"write_usage_csv: usage has no {key!r} (pass slice_ids to usage_over_training for by='slice')")
    frac = np.asarray(usage[key])
    cols = _labels(names, frac.shape[1], "code_" if by == "code" else "slice_", "write_usage_csv")
    p = _path(path)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", *cols])
        for s, row in zip(np.asarray(usage["steps"]), frac):
            w.writerow([int(s), *(repr(float(v)) for v in row)])
    return p


# ----------------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------------


def figure(width: float, height: float, *, layout: Optional[str] = "constrained"):
    """A matplotlib ``Figure`` of ``width × height`` inches on its own Agg canvas (no pyplot state);
    ``layout=None`` leaves the layout to the caller (e.g. ``fig.tight_layout()``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> pathlib.Path:
    p = _path(path)
    fig.savefig(p, dpi=120)
    return p


def _palette(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(max(n, 1))]


def plot_reuse_matrix(
    matrix: Any,
    path: Union[str, os.PathLike],
    row_names: Optional[Sequence[str]] = None,
    col_names: Optional[Sequence[str]] = None,
    *,
    cluster: bool = True,
    title: str = "Skill reuse w(i <- j)",
) -> pathlib.Path:
    """Heat map of a reuse matrix (Fig. 4.6), rows in hierarchical-clustering order with the dendrogram
    on the left (``cluster=True`` and at least 2 rows), every cell annotated with its value."""
    from scipy.cluster import hierarchy

    m = np.asarray(matrix, np.float64)
    if m.ndim != 2:
        raise ValueError(f"plot_reuse_matrix: expected a matrix, got shape {m.shape}")
    rows = _labels(row_names, m.shape[0], "b", "plot_reuse_matrix rows")
    cols = _labels(col_names, m.shape[1], "s", "plot_reuse_matrix columns")
    show_tree = cluster and m.shape[0] >= 2
    order = np.arange(m.shape[0])
    fig = figure(1.6 + 0.7 * m.shape[1] + (1.2 if show_tree else 0.0), 1.2 + 0.5 * m.shape[0])
    if show_tree:
        _, link = cluster_rows(m)
        ax_tree, ax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, max(2.0, 0.6 * m.shape[1])]})
        dn = hierarchy.dendrogram(link, no_plot=True, orientation="left")
        for xs, ys in zip(dn["icoord"], dn["dcoord"]):
            # leaf i of dn["leaves"] sits at 5 + 10 i; map it onto heat-map row i (row 0 on top)
            ax_tree.plot(ys, (np.asarray(xs) - 5.0) / 10.0, color="k", lw=1.0)
        ax_tree.set_ylim(m.shape[0] - 0.5, -0.5)
        ax_tree.invert_xaxis()
        ax_tree.set_axis_off()
        order = np.asarray(dn["leaves"], np.int64)
    else:
        ax = fig.subplots(1, 1)
    shown = m[order]
    im = ax.imshow(shown, cmap="magma", vmin=0.0, vmax=max(1e-12, float(shown.max())), aspect="auto")
    ax.set_xticks(range(m.shape[1]), cols, rotation=45, ha="right")
    ax.set_yticks(range(m.shape[0]), [rows[i] for i in order])
    ax.set_xlabel("slice used (behaviour j)")
    ax.set_ylabel("behaviour executed (i)")
    hi = float(shown.max())
    for i in range(shown.shape[0]):
        for j in range(shown.shape[1]):
            v = shown[i, j]
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", fontsize=7, color="k" if v > 0.6 * hi else "w")
    ax.set_title(title)
    fig.colorbar(im, ax=ax, shrink=0.8)
    return _save(fig, path)


def plot_skill_trace(
    records: Sequence[Mapping[str, Any]],
    path: Union[str, os.PathLike],
    *,
    weights: Optional[Any] = None,
    slice_names: Optional[Sequence[str]] = None,
    title: str = "Skill trace",
) -> pathlib.Path:
    """Strip chart of a :func:`skill_trace`: one bar per run of a codeword (colour = slice, label =
    code name), and below it the composer weights per slice over the same steps when ``weights``
    (``(T, K)``) is given."""
    if not records:
        raise ValueError("plot_skill_trace: expected at least one record, got none")
    segs = trace_segments(records)
    n_slices = max(int(r["slice"]) for r in records) + 1
    if weights is not None:
        weights = np.asarray(weights, np.float64)
        if weights.ndim != 2 or weights.shape[0] != len(records):
            raise ValueError(f"plot_skill_trace: weights must be (T={len(records)}, K), got {weights.shape}")
        n_slices = max(n_slices, weights.shape[1])
    colors = _palette(n_slices)
    fig = figure(10.0, 3.8 if weights is not None else 2.2)
    axes = fig.subplots(2 if weights is not None else 1, 1, sharex=True, squeeze=False)[:, 0]
    ax = axes[0]
    codes = sorted({(int(r["slice"]), int(r["code"])) for r in records})
    row_of = {c: i for i, (_, c) in enumerate(codes)}
    label_of = {int(r["code"]): str(r["code_name"]) for r in records}
    named = set()
    slice_label = ([str(x) for x in slice_names] if slice_names is not None and len(slice_names) >= n_slices
                   else [str(i) for i in range(n_slices)])
    for s in segs:
        row, k = row_of[int(s["code"])], int(s["slice"])
        label = None if k in named else f"codeword of slice {slice_label[k]}"
        named.add(k)
        ax.broken_barh([(s["start"], s["length"])], (row - 0.4, 0.8), color=colors[k % len(colors)], label=label)
    if named:
        ax.legend(loc="upper right", fontsize=6, ncol=min(len(named), 4))
    ax.set_yticks(range(len(codes)), [label_of[c] for _, c in codes])
    ax.set_ylim(-0.6, len(codes) - 0.4)
    ax.set_ylabel("codeword")
    ax.set_title(title)
    if weights is not None:
        steps = np.array([r["step"] for r in records])
        names = _labels(slice_names, weights.shape[1], "slice ", "plot_skill_trace slice_names")
        axes[1].stackplot(steps, weights.T, labels=names, colors=colors[: weights.shape[1]])
        axes[1].set_ylim(0.0, 1.0)
        axes[1].set_ylabel("composer w")
        axes[1].set_title("composer weight of each slice", fontsize=9)
        axes[1].legend(loc="upper right", fontsize=7, ncol=min(weights.shape[1], 4))
    axes[-1].set_xlabel("env step of the traced episode")
    return _save(fig, path)


def plot_usage(
    usage: Mapping[str, Any],
    path: Union[str, os.PathLike],
    *,
    by: str = "slice",
    names: Optional[Sequence[str]] = None,
    title: str = "Codeword usage over training",
) -> pathlib.Path:
    """Stacked area of :func:`usage_over_training` fractions per slice (``by='slice'``) or per code."""
    key = {"code": "fraction", "slice": "slice_fraction"}.get(by)
    if key is None:
        raise ValueError(f"plot_usage: by must be 'code' or 'slice', got {by!r}")
    if key not in usage:
        raise ValueError(f"plot_usage: usage has no {key!r} (pass slice_ids to usage_over_training for by='slice')")
    frac = np.asarray(usage[key], np.float64)
    steps = np.asarray(usage["steps"])
    keep = np.flatnonzero(frac.sum(axis=0) > 0) if by == "code" else np.arange(frac.shape[1])
    labels = _labels(names, frac.shape[1], "code " if by == "code" else "slice ", "plot_usage")
    fig = figure(8.0, 3.5)
    ax = fig.subplots(1, 1)
    if keep.size:
        ax.stackplot(steps, frac[:, keep].T, labels=[labels[i] for i in keep], colors=_palette(int(keep.size)))
        if keep.size <= 20:
            ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("PPO update (counted over the whole curriculum)")
    ax.set_ylabel("fraction of selections")
    ax.set_title(title)
    return _save(fig, path)


# ----------------------------------------------------------------------------------------------------
# Comparison of the methods of one curriculum (Fig. 4.5, forgetting table, training curves)
# ----------------------------------------------------------------------------------------------------


def speedup_table(results: Mapping[str, Mapping[str, Any]], names: Sequence[str]) -> list[dict]:
    """Per behaviour: epochs of every method and baseline ÷ STRIDE epochs (Fig. 4.5); ``censored`` marks a
    ratio whose numerator or denominator hit the cap. ``results[method]["behaviours"]`` holds the
    per-behaviour results of :func:`jaxprior.stride.curriculum.run_curriculum`."""
    rows = []
    by = {m: {r["behaviour"]: r for r in results[m]["behaviours"]} for m in results}
    for i, n in enumerate(names):
        row = {"index": i + 1, "behaviour": n}
        for m in results:
            r = by[m].get(n)
            row[f"{m}_epochs"] = r["epochs_to_threshold"] if r else None
            row[f"{m}_reached"] = r["reached"] if r else None
        s = by.get("stride", {}).get(n)
        for m in results:
            if m == "stride":
                continue
            b = by[m].get(n)
            row[f"speedup_vs_{m}"] = (b["epochs_to_threshold"] / s["epochs_to_threshold"]) if (s and b) else None
            row[f"censored_vs_{m}"] = (not (s["reached"] and b["reached"])) if (s and b) else None
        rows.append(row)
    return rows


def plot_speedup(rows: Sequence[Mapping[str, Any]], names: Sequence[str], methods: Sequence[str],
                 path: Union[str, os.PathLike]) -> pathlib.Path:
    """Fig. 4.5 as bars: per behaviour, each baseline's epochs ÷ STRIDE's (:func:`speedup_table` ``rows``); a
    ratio whose run hit the cap (``censored``) is hatched. With no ratio to draw (no baseline run, or none
    measured) the figure says so in its title and its only panel instead of showing empty axes."""
    fig = figure(max(4, 1.2 * len(names)), 3.5, layout=None)
    ax = fig.add_subplot(1, 1, 1)
    others = [m for m in methods if m != "stride"]
    width = 0.8 / max(1, len(others))
    drawn = False
    for k, m in enumerate(others):
        vals = np.array([r.get(f"speedup_vs_{m}") or np.nan for r in rows], np.float64)
        censored = np.array([bool(r.get(f"censored_vs_{m}")) for r in rows])
        x = np.arange(len(names)) + k * width
        ok = np.isfinite(vals)
        if np.any(ok & ~censored):
            ax.bar(x[ok & ~censored], vals[ok & ~censored], width, label=f"{m} ÷ stride", color=f"C{k}")
        if np.any(ok & censored):
            ax.bar(x[ok & censored], vals[ok & censored], width, color=f"C{k}", alpha=0.5, hatch="//",
                   label=f"{m} ÷ stride, censored (a run hit the update cap)")
        drawn = drawn or bool(np.any(ok))
    if not drawn:
        why = "no baseline was run" if not others else "no behaviour has a ratio (a method stopped before it)"
        ax.text(0.5, 0.5, f"nothing to draw: {why}", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        ax.set_title(f"Fig. 4.5: no speed-up to draw ({why})", fontsize=9)
    else:
        ax.axhline(1.0, ls="--", c="k", lw=1, label="1 = as fast as STRIDE")
        ax.set_xticks(np.arange(len(names)) + 0.4 - width / 2)
        ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
        ax.set_xlabel("behaviour (curriculum order)")
        ax.set_ylabel("speed-up (baseline epochs ÷ STRIDE epochs)")
        ax.set_title("Fig. 4.5: baseline epochs ÷ STRIDE epochs to the success threshold", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    p = _path(path)
    fig.savefig(p, dpi=120)
    return p


def plot_forgetting(forgetting: Mapping[str, Sequence[Mapping[str, Any]]], names: Sequence[str],
                    path: Union[str, os.PathLike]) -> pathlib.Path:
    """One panel per method: the mean style reward of every earlier behaviour after each later one was trained
    (``forgetting[method]``: the forgetting-table rows of :func:`jaxprior.stride.curriculum.run_curriculum`)."""
    fig = figure(4.0 * len(forgetting), 3.2, layout=None)
    for k, m in enumerate(forgetting):
        ax = fig.add_subplot(1, len(forgetting), k + 1)
        drawn = False
        for j, n in enumerate(names):
            pts = [(r["after_index"], r["style"]) for r in forgetting[m] if r["behaviour_index"] == j + 1]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker="o", label=n)
                drawn = True
        ax.set_title(f"{m}: style of earlier behaviours", fontsize=9)
        ax.set_xlabel("after training behaviour #")
        ax.set_ylabel("mean style reward")
        if drawn:
            ax.legend(fontsize=6)
            from matplotlib.ticker import MaxNLocator

            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        else:
            ax.text(0.5, 0.5, "no earlier behaviour to evaluate", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    p = _path(path)
    fig.savefig(p, dpi=120)
    return p


def reuse_summary(weights: Sequence[Any], names: Sequence[str], num_slices: int,
                  out_dir: Union[str, os.PathLike]) -> dict:
    """The reuse analysis of a STRIDE curriculum (§4.6.2, Fig. 4.6) from ``weights[i]``, the composer weights
    ``(1, slices)`` of behaviour ``i``'s final evaluation: writes ``reuse_matrix.csv/png`` (all slices) and
    ``reuse_matrix_earlier.csv/png`` (earlier slices only, Fig. 4.6's columns) under ``out_dir`` and returns
    ``{"matrix", "matrix_earlier", "cluster_order"}`` with the Gini figures of :func:`reuse_gini` (primary:
    ``gini_existing`` / ``mean_gini_existing``, each row over the slots that exist when it is learned)."""
    out = pathlib.Path(out_dir)
    count = len(names)
    every = reuse_matrix(weights, num_slices=num_slices)[:, :count]
    earlier = reuse_matrix(weights, num_slices=num_slices, include_current=False)[:, :count]
    write_matrix_csv(out / "reuse_matrix.csv", every, names, names)
    write_matrix_csv(out / "reuse_matrix_earlier.csv", earlier, names, names)
    plot_reuse_matrix(every, out / "reuse_matrix.png", names, names, cluster=count > 1)
    plot_reuse_matrix(earlier, out / "reuse_matrix_earlier.png", names, names, cluster=count > 1,
                      title="Skill reuse from earlier slices (Fig. 4.6)")
    order, _ = cluster_rows(every)
    return {"matrix": every.tolist(), "matrix_earlier": earlier.tolist(), **reuse_gini(every, earlier),
            "cluster_order": [names[i] for i in order]}


def plot_training_curves(series: Mapping[tuple[str, str], Sequence[Mapping[str, Any]]], names: Sequence[str],
                         methods: Sequence[str], keys: Sequence[str], thresholds: Mapping[str, float],
                         min_updates: int, path: Union[str, os.PathLike]) -> pathlib.Path:
    """One column per metric of ``keys``, one panel row per behaviour: ``series[(method, behaviour)]`` (rows with
    ``step``, ``env_steps`` where logged, and the keys) per method against env steps (PPO iterations when a row
    lacks them), a dashed line at each positive ``thresholds[key]`` (the success test's) and a dotted one where
    ``min_updates`` ends; the style reward on a symlog axis. One legend for the figure names every line."""
    rows = [r for pts in series.values() for r in pts]
    by_env = bool(rows) and all(np.isfinite(r.get("env_steps", np.nan)) for r in rows)
    x_of = (lambda r: r["env_steps"]) if by_env else (lambda r: r["step"])
    per_update = (rows[0]["env_steps"] / max(rows[0]["step"], 1)) if by_env else 1.0
    fig = figure(3.6 * len(keys), 2.6 * len(names) + 0.6, layout=None)
    for bi, n in enumerate(names):
        for ki, k in enumerate(keys):
            ax = fig.add_subplot(len(names), len(keys), bi * len(keys) + ki + 1)
            for mi, m in enumerate(methods):
                pts = series.get((m, n))
                if pts:
                    ax.plot([x_of(r) for r in pts], [r[k] for r in pts], lw=1, label=m, color=f"C{mi}")
            if thresholds[k] > 0:
                ax.axhline(thresholds[k], ls="--", c="k", lw=0.8, label="success threshold")
            ax.axvline(min_updates * per_update, ls=":", c="gray", lw=0.8,
                       label=f"no success before update {min_updates}")
            if k == "amp/style_reward":
                ax.set_yscale("symlog", linthresh=0.01)
                ax.set_ylim(bottom=0.0)
            ax.set_title(f"{n}: {k}" + (f" (threshold {thresholds[k]:g})" if thresholds[k] > 0 else ""), fontsize=8)
            ax.set_xlabel("env steps" if by_env else "PPO iteration", fontsize=7)
            ax.set_ylabel(k, fontsize=7)
            ax.tick_params(labelsize=6)
    handles = {}
    for ax in fig.axes:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 5), fontsize=7)
    fig.tight_layout(rect=(0, 0.6 / (2.6 * len(names) + 0.6), 1, 1))
    p = _path(path)
    fig.savefig(p, dpi=110)
    return p
