"""The task-solving frontier of chapter 2's policies (issue #35, point 1).

Table 2.6 compares the reward settings by their means over seeds. When fewer infractions come only from not
reaching the goal (a policy that stays still commits none), a mean hides it. The frontier compares them at
*equal task success* instead: over every final policy of a setting (seeds × budgets × weights × variants),
a quantity that should fall under a prior (total infractions for Safety; the distance of torque, power and
fuel to the experts' interquartile range for Dynamic) is fitted against the policies' task measure (final
goal distance, or success rate), and a prior setting's fit is compared with Task's at the same task measure.

* :func:`load_records`: the per-policy final records of a ``reward train`` run directory (its
  ``summary.json``) or of a committed ``summary.json``-like file (``finals``: setting -> one record per seed).
* :func:`fit_line`: the frontier of one setting, the least-squares line ``y = a + b x`` (one ``x`` value:
  the mean, valid at that ``x`` only). It is a *linear* frontier: the simplest that can be compared at an
  equal ``x``; a monotone or curved one needs more policies than the committed runs hold.
* :func:`compare_at`: prior setting − Task at given ``x`` values, with a percentile bootstrap interval over
  policies (each setting's policies resampled on their own, :func:`jaxprior.reward.stats.bootstrap_ci`'s
  scheme), only inside the ``x`` range both settings cover (never extrapolated).
"""

from __future__ import annotations

import csv
import json
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from jaxprior.reward.stats import distance_to_range

__all__ = ["QUANTITIES", "TASK_MEASURES", "load_records", "fit_line", "common_support", "compare_at", "frontier_table"]

#: Record key -> (Table 2.6 label of its expert range or None, description). The quantities a prior should lower.
QUANTITIES = {
    "total_infractions": (None, "total infractions"),
    "torque_iqr_distance": ("Avg. Torque (in %)", "torque % distance to the expert IQR"),
    "power_iqr_distance": ("Avg. Power (in %)", "power % distance to the expert IQR"),
    "fuel_iqr_distance": ("Avg. Fuel Consumption (in %)", "fuel L/h distance to the expert IQR"),
}
#: The task measures the frontier is drawn against.
TASK_MEASURES = {"final_goal_distance": "final goal distance (m)", "success_rate": "success rate"}
#: Table 2.6 label -> the final record's key (the fuel key is fuel_rate_avg_lph since the L/h relabelling).
VALUE_KEYS = {"Avg. Torque (in %)": "engine_torque_avg_pct", "Avg. Power (in %)": "engine_avg_power_pct",
              "Avg. Fuel Consumption (in %)": "fuel_rate_avg_lph"}


class FrontierInputError(ValueError):
    """An input that holds no per-policy records, or records without a key the frontier needs."""


def summary_of(path: pathlib.Path) -> tuple[pathlib.Path, dict]:
    if path.is_dir():
        path = path / "summary.json"
    if not path.is_file():
        raise FrontierInputError(f"{path}: not found; expected a reward run directory (with summary.json) or a "
                                 "summary.json-like file")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError) as e:
        raise FrontierInputError(f"{path}: not a JSON file ({e}); expected a reward run's summary.json") from None
    if not isinstance(data, dict) or not isinstance(data.get("finals"), dict):
        raise FrontierInputError(f"{path}: holds no 'finals' (setting -> per-seed records); expected a reward run's "
                                 "summary.json (a table of means alone has no per-policy rows)")
    return path, data


def load_records(path, *, label: str | None = None, expert_iqr: dict | None = None) -> list[dict]:
    """The final policies recorded in ``path`` (a run directory or a summary-like JSON file), one dict each.

    Each record holds ``source`` (the file), ``label`` (``label`` or the file's name), ``setting``, ``seed``
    (from the file's ``config.seeds`` when recorded, else the position), ``budget`` (``config.ppo.total_env_steps``
    or None), the final values, and the distance of torque / power / fuel to the experts' IQR: from the file's
    ``expert_iqr`` or, where the file records none, from ``expert_iqr`` (the caller's, e.g. another file of the
    same dataset); NaN without either.
    """
    path = pathlib.Path(path)
    src, data = summary_of(path)
    cfg = data.get("config") or {}
    seeds = list(cfg.get("seeds") or [])
    budget = (cfg.get("ppo") or {}).get("total_env_steps")
    iqr = data.get("expert_iqr") or expert_iqr
    records = []
    for setting, finals in data["finals"].items():
        for i, f in enumerate(finals):
            missing = [k for k in ("total_infractions", "final_goal_distance", "success_rate") if k not in f]
            if missing:
                raise FrontierInputError(f"{src}: the {setting} record {i} lacks {', '.join(missing)}")
            rec = {"source": str(src), "label": label or src.stem, "setting": setting,
                   "seed": seeds[i] if i < len(seeds) else i, "budget": budget,
                   "success_rate": float(f["success_rate"]), "final_goal_distance": float(f["final_goal_distance"]),
                   "total_infractions": float(f["total_infractions"])}
            for qty, (range_label, _) in QUANTITIES.items():
                if range_label is None:
                    continue
                value = f.get(VALUE_KEYS[range_label])
                rec[VALUE_KEYS[range_label]] = float(value) if value is not None else float("nan")
                rec[qty] = (float(distance_to_range([value], *iqr[range_label])[0])
                            if iqr is not None and value is not None else float("nan"))
            records.append(rec)
    return records


def fit_line(x, y) -> tuple[float, float] | None:
    """Least-squares ``(a, b)`` of ``y = a + b x``; ``(mean y, 0)`` when every ``x`` is the same (then valid at
    that ``x`` only: :func:`common_support` is a point); None without a point."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if len(x) == 0:
        return None
    if np.ptp(x) == 0:
        return float(y.mean()), 0.0
    b, a = np.polyfit(x, y, 1)
    return float(a), float(b)


def common_support(*xs) -> tuple[float, float] | None:
    """The ``x`` interval every sample covers (from the largest minimum to the smallest maximum), or None."""
    lo, hi = max(float(np.min(x)) for x in xs), min(float(np.max(x)) for x in xs)
    return (lo, hi) if lo <= hi else None


def compare_at(task_x, task_y, prior_x, prior_y, at: Sequence[float] | None = None, *, n: int = 2000,
               seed: int = 0, level: float = 0.95) -> dict:
    """Prior setting − Task of the fitted frontiers at ``x`` values ``at`` (default: the two ends and the middle
    of :func:`common_support`), with a percentile bootstrap interval over policies.

    Each resample draws the Task policies and the prior setting's policies with replacement on their own and
    refits both lines; a resample in which a side's ``x`` values are all equal while the support is wider than
    a point is dropped (its line is undefined) and counted in ``dropped``. Returns ``support`` (None when the
    settings share no ``x`` range: then nothing is compared and ``points`` is empty) and, per point, ``x``,
    ``diff``, ``ci`` and ``below`` (True when the whole interval is under 0, False when above, None otherwise).
    """
    tx, ty, px, py = (np.asarray(v, np.float64) for v in (task_x, task_y, prior_x, prior_y))
    support = common_support(tx, px) if len(tx) and len(px) else None
    out = {"support": support, "n_task": len(tx), "n_prior": len(px), "points": [], "dropped": 0, "resamples": n}
    if support is None:
        return out
    if at is None:
        at = sorted({support[0], 0.5 * (support[0] + support[1]), support[1]})
    at = np.asarray([a for a in at if support[0] <= a <= support[1]], np.float64)
    point = support[0] == support[1]

    def diffs(x1, y1, x2, y2):
        (a1, b1), (a2, b2) = fit_line(x1, y1), fit_line(x2, y2)
        return (a2 + b2 * at) - (a1 + b1 * at)

    est = diffs(tx, ty, px, py)
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(n):
        i, j = rng.integers(0, len(tx), len(tx)), rng.integers(0, len(px), len(px))
        if not point and (np.ptp(tx[i]) == 0 or np.ptp(px[j]) == 0):
            out["dropped"] += 1
            continue
        boots.append(diffs(tx[i], ty[i], px[j], py[j]))
    boots = np.asarray(boots)
    for k, x0 in enumerate(at):
        if len(boots):
            lo, hi = (float(q) for q in np.quantile(boots[:, k], [(1 - level) / 2, (1 + level) / 2]))
        else:
            lo = hi = float("nan")
        out["points"].append({"x": float(x0), "diff": float(est[k]), "ci": [lo, hi],
                              "below": True if hi < 0 else (False if lo > 0 else None)})
    return out


def frontier_table(records: Sequence[dict], *, task_measure: str = "final_goal_distance",
                   pairs: Sequence[tuple[str, str]] | None = None, n: int = 2000, seed: int = 0) -> list[dict]:
    """Every (prior setting, quantity) comparison with Task over ``records`` (pooled across sources).

    ``pairs`` (setting, quantity) defaults to the thesis' claims: Safety and Dynamic+Safety on infractions,
    Dynamic and Dynamic+Safety on each expert-IQR distance. Records whose quantity is NaN are left out.
    """
    if task_measure not in TASK_MEASURES:
        raise FrontierInputError(f"task measure {task_measure!r}: expected one of {sorted(TASK_MEASURES)}")
    if pairs is None:
        pairs = [(s, "total_infractions") for s in ("safety", "dynamic_safety")]
        pairs += [(s, q) for q in list(QUANTITIES)[1:] for s in ("dynamic", "dynamic_safety")]
    rows = []
    for setting, qty in pairs:
        def xy(name):
            rs = [r for r in records if r["setting"] == name and np.isfinite(r.get(qty, np.nan))]
            return np.array([r[task_measure] for r in rs]), np.array([r[qty] for r in rs])

        (tx, ty), (px, py) = xy("task"), xy(setting)
        if not len(tx) or not len(px):
            continue
        cmp = compare_at(tx, ty, px, py, n=n, seed=seed)
        rows.append({"setting": setting, "quantity": qty, "task_measure": task_measure,
                     "task_fit": fit_line(tx, ty), "prior_fit": fit_line(px, py), **cmp})
    return rows


def dedupe(records: Sequence[dict]) -> tuple[list[dict], list[tuple[str, str]]]:
    """``records`` without repeats of one policy (same setting and the same final values to the last digit,
    e.g. a Task column a results file copied from another run); returns ``(kept, [(dropped source, kept
    source), ...])``."""
    keys = ("success_rate", "final_goal_distance", "total_infractions", *VALUE_KEYS.values())
    seen: dict = {}
    kept, dropped = [], []
    for r in records:
        k = (r["setting"], *(repr(r.get(key)) for key in keys))
        if k in seen:
            dropped.append((r["source"], seen[k]["source"]))
            continue
        seen[k] = r
        kept.append(r)
    return kept, dropped


def _relative(path: str) -> str:
    """``path`` relative to the working directory when it lies under it (a committed file's repository path)."""
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def _fmt_fit(fit) -> str:
    return "—" if fit is None else f"{fit[0]:.2f} {fit[1]:+.2f}·x"


def write_report(records: Sequence[dict], prefix, *, title: str, notes: str = "", n: int = 2000,
                 seed: int = 0) -> dict:
    """``prefix.csv`` (one row per policy), ``prefix.json`` (every comparison of :func:`frontier_table` for both
    task measures), ``prefix.png`` (each quantity against each task measure, one colour per setting, with the
    fitted lines) and ``prefix.md`` (``title``, ``notes``, the comparison tables); returns the JSON's dict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prefix = pathlib.Path(prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    out = lambda ext: prefix.parent / f"{prefix.name}.{ext}"  # noqa: E731  (a prefix may hold dots)
    cols = ["label", "setting", "seed", "budget", "success_rate", "final_goal_distance", "total_infractions",
            *VALUE_KEYS.values(), *list(QUANTITIES)[1:], "source"]
    with open(out("csv"), "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(cols)
        for r in records:
            writer.writerow([_relative(r[c]) if c == "source" else ("" if r.get(c) is None else r.get(c))
                             for c in cols])
    tables = {m: frontier_table(records, task_measure=m, n=n, seed=seed) for m in TASK_MEASURES}
    result = {"n_policies": {s: sum(r["setting"] == s for r in records) for s in sorted({r["setting"] for r in records})},
              "resamples": n, "comparisons": tables}
    out("json").write_text(json.dumps(result, indent=1, default=float) + "\n")

    settings = [s for s in ("task", "dynamic", "safety", "dynamic_safety") if any(r["setting"] == s for r in records)]
    fig, axes = plt.subplots(len(QUANTITIES), len(TASK_MEASURES), figsize=(10, 3.2 * len(QUANTITIES)), squeeze=False)
    for i, (qty, (_, ylabel)) in enumerate(QUANTITIES.items()):
        for j, (measure, xlabel) in enumerate(TASK_MEASURES.items()):
            ax = axes[i][j]
            for k, s in enumerate(settings):
                rs = [r for r in records if r["setting"] == s and np.isfinite(r.get(qty, np.nan))]
                if not rs:
                    continue
                x, y = np.array([r[measure] for r in rs]), np.array([r[qty] for r in rs])
                ax.scatter(x, y, s=12, color=f"C{k}", alpha=0.7, label=f"{s} ({len(rs)} policies)")
                fit = fit_line(x, y)
                if fit is not None and np.ptp(x) > 0:
                    grid = np.linspace(x.min(), x.max(), 20)
                    ax.plot(grid, fit[0] + fit[1] * grid, color=f"C{k}", lw=1.2)
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Final policies: points, and each setting's least-squares line over the x it covers", fontsize=10)
    fig.tight_layout()
    fig.savefig(out("png"), dpi=100)
    plt.close(fig)

    verdict = {True: "yes (below Task)", False: "no (above Task)", None: "not resolved (interval holds 0)"}
    lines = [f"# {title}\n", notes, "\n"]
    lines.append("Policies per setting: " + ", ".join(f"{s} {k}" for s, k in result["n_policies"].items()) + ".\n")
    for measure, rows in tables.items():
        lines.append(f"\n## Against {TASK_MEASURES[measure]}\n")
        lines.append("| setting | quantity | Task fit a + b·x | setting fit | common x range | at x | setting − Task "
                     f"[95 % bootstrap, {n} resamples] | frontier below Task's? |\n|---|---|---|---|---|---|---|---|\n")
        for r in rows:
            sup = "none" if r["support"] is None else f"{r['support'][0]:.2f}–{r['support'][1]:.2f}"
            head = (f"| {r['setting']} | {QUANTITIES[r['quantity']][1]} | {_fmt_fit(r['task_fit'])} | "
                    f"{_fmt_fit(r['prior_fit'])} | {sup} ")
            if not r["points"]:
                lines.append(head + "| — | no common range: not comparable at equal task measure | — |\n")
            for p in r["points"]:
                lines.append(head + f"| {p['x']:.2f} | {p['diff']:+.2f} [{p['ci'][0]:+.2f}, {p['ci'][1]:+.2f}] | "
                             f"{verdict[p['below']]} |\n")
            if r["dropped"]:
                lines.append(f"| | | | | | | {r['dropped']} of {r['resamples']} resamples dropped (one x value) | |\n")
    lines.append(f"\n![frontier]({out('png').name})\n")
    out("md").write_text("".join(lines))
    return result
