"""Dataset figures of thesis §2.2.3: Fig. 2.6 (score and duration per session) and Fig. 2.7 (Pearson correlations).

``reward make-dataset`` writes both next to the sessions it simulates:

* ``fig_2_6.png``, two panels. Left: every session's Table 2.2 score, sorted, experts (score > -25) in
  blue. Right: each session's duration in seconds against its score.
* ``fig_2_7.png`` and ``fig_2_7_pearson.json`` (labels and matrix; not a CSV, which the dataset loader
  would take for an unlisted session): the Pearson correlation matrix of per-session quantities.
  - Machine side (Table 2.1): the running averages at the session end, fuel used, idle time, and the
    mean bucket height.
  - Session side: duration, Table 2.2 score, and each infraction counter's total.
  - Operator side (simulated datasets only, from ``operators.json``): the latent skill and the parameters
    it draws.

The thesis used its Fig. 2.7 to choose the three dynamic inputs (average power, torque and fuel rate).
Ours shows how the simulated population ties the same quantities to skill and score.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np

from jaxprior.envs.excavator import events
from jaxprior.reward.dataset import Dataset

__all__ = ["session_table", "pearson", "plot_fig_2_6", "plot_fig_2_7", "write_dataset_figures"]

#: Per-session machine quantities: label -> (session column, how it is reduced over the session).
_MACHINE = {
    "avg power % (end)": ("engine_avg_power_pct", "last"),
    "avg torque % (end)": ("engine_torque_avg_pct", "last"),
    "avg fuel rate L/h (end)": ("fuel_rate_avg_lph", "last"),
    "avg rpm % (end)": ("engine_rpm_avg_pct", "last"),
    "fuel used L": ("fuel_used_l", "last"),
    "idle time s": ("idle_time_s", "last"),
    "mean bucket height m": ("bucket_height_m", "mean"),
}
#: Operator parameters shown from ``operators.json`` (simulated datasets).
_OPERATOR = ("skill", "reaction_lag", "overshoot", "jerk_amplitude", "clearance_m", "corner_cut_m", "speed",
             "hesitation_rate_hz")


def session_table(dataset: Dataset) -> tuple[list[str], np.ndarray]:
    """``(labels, values)``: one row per session (in ``dataset.ids`` order), one column per quantity.

    A machine quantity missing from any session file is left out, as are operator parameters when the
    dataset has no ``operators.json``.
    """
    ids = list(dataset.ids)
    cols: dict[str, list[float]] = {"duration s": [], "Table 2.2 score": []}
    for c in events.COUNTERS:
        cols[f"{c} (total)"] = []
    machine = {k: v for k, v in _MACHINE.items() if all(v[0] in dataset[i].columns for i in ids)}
    for k in machine:
        cols[k] = []
    for sid in ids:
        s, row = dataset[sid], dataset.index[sid]
        cols["duration s"].append(float(s["time_s"][-1]))
        cols["Table 2.2 score"].append(float(row.score))
        for c in events.COUNTERS:
            cols[f"{c} (total)"].append(float(np.sum(s[c])))
        for k, (col, how) in machine.items():
            v = np.asarray(s[col], np.float64)
            cols[k].append(float(v[-1] if how == "last" else v.mean()))
    meta_path = pathlib.Path(dataset.directory) / "operators.json"
    if meta_path.exists():
        params = json.loads(meta_path.read_text()).get("params", {})
        for name in _OPERATOR:
            if name in params:
                cols[f"operator {name}"] = [float(params[name][int(sid.rsplit("_", 1)[1])]) for sid in ids]
    labels = list(cols)
    return labels, np.asarray([cols[k] for k in labels], np.float64).T


def pearson(values: np.ndarray) -> np.ndarray:
    """Pearson correlation matrix of the columns of ``values``; a constant column correlates 0 (not NaN)."""
    x = np.asarray(values, np.float64)
    x = x - x.mean(0)
    norm = np.sqrt((x**2).sum(0))
    safe = np.where(norm > 0, norm, 1.0)
    r = (x.T @ x) / np.outer(safe, safe)
    r[norm == 0, :] = 0.0
    r[:, norm == 0] = 0.0
    return r


def plot_fig_2_6(dataset: Dataset, path: pathlib.Path) -> pathlib.Path:
    """Fig. 2.6: sorted session scores (experts highlighted) and duration against score."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ids = list(dataset.ids)
    score = np.array([dataset.index[i].score for i in ids], np.float64)
    expert = np.array([dataset.index[i].expert for i in ids], bool)
    duration = np.array([float(dataset[i]["time_s"][-1]) for i in ids])
    order = np.argsort(-score, kind="mergesort")
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    colors = np.where(expert[order], "tab:blue", "tab:red")
    a.scatter(np.arange(len(ids)), score[order], c=colors, s=8, label="session score (blue: expert, red: novice)")
    a.axhline(events.EXPERT_THRESHOLD, color="k", lw=0.7, ls="--", label=f"expert threshold ({events.EXPERT_THRESHOLD:g})")
    a.legend(fontsize=7)
    a.set_xlabel("session (sorted by score)")
    a.set_ylabel("Table 2.2 score")
    a.set_title(f"{expert.sum()} experts (blue, score > {events.EXPERT_THRESHOLD:g}) of {len(ids)} sessions", fontsize=9)
    b.scatter(score[~expert], duration[~expert], s=10, c="tab:red", label="novice")
    b.scatter(score[expert], duration[expert], s=10, c="tab:blue", label="expert")
    b.axvline(events.EXPERT_THRESHOLD, color="k", lw=0.7, ls="--", label="expert threshold")
    b.set_xlabel("Table 2.2 score")
    b.set_ylabel("duration (s)")
    b.legend(fontsize=8)
    fig.suptitle("Fig. 2.6 (ours): score and duration of each simulated operator session", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_fig_2_7(dataset: Dataset, path: pathlib.Path, json_path: pathlib.Path | None = None) -> pathlib.Path:
    """Fig. 2.7: Pearson heat-map of :func:`session_table`; labels and matrix also go to ``json_path`` when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, values = session_table(dataset)
    r = pearson(values)
    if json_path is not None:
        pathlib.Path(json_path).write_text(json.dumps({"labels": labels, "pearson": np.round(r, 4).tolist(),
                                                       "sessions": len(dataset.ids)}, indent=1) + "\n")
    n = len(labels)
    fig, ax = plt.subplots(figsize=(0.42 * n + 3, 0.42 * n + 2))
    im = ax.imshow(r, cmap="RdBu_r", vmin=-1, vmax=1)
    ax.set_xticks(range(n), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(n), labels, fontsize=7)
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{r[i, j]:.1f}", ha="center", va="center", fontsize=5,
                    color="white" if abs(r[i, j]) > 0.6 else "black")
    fig.colorbar(im, ax=ax, fraction=0.04)
    ax.set_title(f"Fig. 2.7 (ours): Pearson correlation over {len(dataset.ids)} sessions", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_dataset_figures(dataset: Dataset) -> list[pathlib.Path]:
    """Writes ``fig_2_6.png``, ``fig_2_7.png`` and ``fig_2_7_pearson.json`` into the dataset directory."""
    d = pathlib.Path(dataset.directory)
    return [plot_fig_2_6(dataset, d / "fig_2_6.png"),
            plot_fig_2_7(dataset, d / "fig_2_7.png", d / "fig_2_7_pearson.json"),
            d / "fig_2_7_pearson.json"]
