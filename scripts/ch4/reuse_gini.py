"""Recompute the reuse Gini of every committed STRIDE curriculum from its committed reuse matrix (issue #31, point 2).

Inputs: every ``docs/results/ch4_*reuse_matrix.csv`` (row i = behaviour i's row-normalised mean composer weight on
each slice, written by ``stride train``; the ``_earlier`` variants are not inputs: they follow from the matrix). For
each it computes :func:`jaxprior.stride.analysis.reuse_gini`:

* the primary figure, row i over the slots that exist while behaviour i is learned (columns 1..i);
* the all-columns figure the run's ``reuse.json`` reported (``gini``, ``mean_gini``), which counts the slots > i,
  zero by construction, and so is inflated;
* row i over the earlier slots only (columns 1..i−1, renormalised: Fig. 4.6's columns), for rows 2..n;
* the primary figure bias-corrected, ``G · i/(i − 1)`` (``gini(..., corrected=True)``): the Gini of i weights is at
  most (i − 1)/i, so without the correction a short early row cannot read as sparse (one slot of i → 1).

The earlier-slots matrix is derived from the matrix (the weight on columns < i, renormalised: what
``reuse_matrix(..., include_current=False)`` computes from the same mean weights). Where the run also committed its
``reuse.json``, the script checks that its matrices and all-columns Gini figures are the ones recomputed here.

Output: ``docs/results/ch4_reuse_gini_20261225.csv`` (one row per curriculum and behaviour) and the summary table on
stdout. ``--check`` compares with the committed CSV instead of writing it (exit 1 on a difference).

    python -m scripts.ch4.reuse_gini [--results DIR] [--out FILE] [--check]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import pathlib
import sys

import numpy as np

from jaxprior.stride import analysis

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_OUT = "ch4_reuse_gini_20261225.csv"
COLUMNS = ("curriculum", "index", "behaviour", "slots", "gini_existing", "gini_all_columns", "gini_earlier_existing",
           "gini_existing_corrected")


def read_matrix(path: pathlib.Path) -> tuple[list[str], list[str], np.ndarray]:
    """``(row names, column names, matrix)`` of a ``write_matrix_csv`` file."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2 or rows[0][0] != "behaviour":
        raise ValueError(f"{path}: expected a reuse-matrix CSV (header 'behaviour,<slices>', one row per behaviour)")
    return [r[0] for r in rows[1:]], rows[0][1:], np.array([[float(v) for v in r[1:]] for r in rows[1:]])


def earlier_matrix(m: np.ndarray) -> np.ndarray:
    """Row i's weight on the columns before i, renormalised (row 1 and rows without earlier weight: zero)."""
    out = np.zeros_like(m)
    for i in range(m.shape[0]):
        total = m[i, :i].sum()
        if total > 0:
            out[i, :i] = m[i, :i] / total
    return out


def curriculum_name(path: pathlib.Path) -> str:
    return path.name[: -len("_reuse_matrix.csv")] if path.name.endswith("_reuse_matrix.csv") else path.stem


def recompute(path: pathlib.Path) -> dict:
    """The Gini figures of one committed matrix, cross-checked with its ``reuse.json`` when one was committed."""
    names, cols, m = read_matrix(path)
    if names != cols:
        raise ValueError(f"{path}: rows {names} and columns {cols} must name the same behaviours in the same order")
    e = earlier_matrix(m)
    g = analysis.reuse_gini(m, e)
    sidecar = path.with_name(path.name.replace("_reuse_matrix.csv", "_reuse.json"))
    checked = False
    if sidecar.exists():
        rec = json.loads(sidecar.read_text())
        np.testing.assert_allclose(np.asarray(rec["matrix"]), m, rtol=0, atol=1e-15, err_msg=str(sidecar))
        np.testing.assert_allclose(np.asarray(rec["matrix_earlier"]), e, rtol=0, atol=1e-12, err_msg=str(sidecar))
        np.testing.assert_allclose(rec["gini"], g["gini_all_columns"], rtol=0, atol=1e-12, err_msg=str(sidecar))
        np.testing.assert_allclose(rec["mean_gini"], g["mean_gini_all_columns"], rtol=0, atol=1e-12, err_msg=str(sidecar))
        checked = True
    corrected = [float(analysis.gini(m[i, : i + 1], corrected=True)) for i in range(m.shape[0])]
    return {"curriculum": curriculum_name(path), "names": names, "reuse_json_checked": checked, **g,
            "gini_existing_corrected": corrected,
            "mean_gini_existing_corrected": float(np.mean(corrected[1:])) if len(corrected) > 1 else None}


def rows_of(results: list[dict]) -> list[dict]:
    out = []
    for r in results:
        for i, name in enumerate(r["names"]):
            out.append({
                "curriculum": r["curriculum"], "index": i + 1, "behaviour": name, "slots": i + 1,
                "gini_existing": repr(r["gini_existing"][i]), "gini_all_columns": repr(r["gini_all_columns"][i]),
                "gini_earlier_existing": repr(r["gini_earlier_existing"][i - 1]) if i >= 1 else "",
                "gini_existing_corrected": repr(r["gini_existing_corrected"][i]) if i >= 1 else "",
            })
    return out


def csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def summary_table(results: list[dict]) -> str:
    lines = ["| curriculum | behaviours | mean Gini, slots ≤ i (rows 2-n) | all columns (rows 2-n) | all columns, all rows "
             "(reported before) | earlier slots only (rows 2-n) | slots ≤ i, corrected (rows 2-n) | reuse.json checked |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        f = lambda v: "—" if v is None else f"{v:.3f}"  # noqa: E731
        lines.append(f"| {r['curriculum']} | {len(r['names'])} | {f(r['mean_gini_existing'])} | "
                     f"{f(r['mean_gini_all_columns_rows2'])} | {f(r['mean_gini_all_columns'])} | "
                     f"{f(r['mean_gini_earlier_existing'])} | {f(r['mean_gini_existing_corrected'])} | "
                     f"{r['reuse_json_checked']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m scripts.ch4.reuse_gini", description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(ROOT / "docs" / "results"), help="folder of the committed ch4 results")
    p.add_argument("--out", default=None, help=f"CSV to write (default RESULTS/{DEFAULT_OUT})")
    p.add_argument("--check", action="store_true", help="compare with the existing CSV instead of writing it")
    a = p.parse_args(argv)
    res_dir = pathlib.Path(a.results)
    paths = sorted(res_dir.glob("ch4_*reuse_matrix.csv"))
    if not paths:
        print(f"reuse_gini: no ch4_*reuse_matrix.csv under {res_dir} (expected the committed chapter-4 results)",
              file=sys.stderr)
        return 2
    results = [recompute(pth) for pth in paths]
    text = csv_text(rows_of(results))
    out = pathlib.Path(a.out) if a.out else res_dir / DEFAULT_OUT
    print(summary_table(results))
    if a.check:
        if not out.exists() or out.read_text() != text:
            print(f"reuse_gini: {out} differs from the recomputation", file=sys.stderr)
            return 1
        print(f"{out}: reproduced")
        return 0
    out.write_text(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
