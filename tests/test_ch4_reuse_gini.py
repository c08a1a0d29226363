"""scripts/ch4/reuse_gini.py on the committed chapter-4 results (issue #31, point 2): it reproduces the all-columns
Gini each run committed in its reuse.json, and the committed ch4_reuse_gini_20261225.csv from the committed matrices."""

import importlib
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


@pytest.fixture(scope="module")
def script():
    return importlib.import_module("scripts.ch4.reuse_gini")


def test_reproduces_a_committed_figure_and_the_committed_csv(script, capsys):
    r = script.recompute(RESULTS / "ch4_cpu_order1_8b_20261218_reuse_matrix.csv")
    committed = json.loads((RESULTS / "ch4_cpu_order1_8b_20261218_reuse.json").read_text())
    assert r["reuse_json_checked"]
    assert r["mean_gini_all_columns"] == pytest.approx(committed["mean_gini"], abs=1e-12)  # the 0.61 of STATUS
    assert r["mean_gini_existing"] == pytest.approx(0.2592, abs=5e-5)  # the audit's 0.26
    assert script.main(["--check"]) == 0  # the committed CSV is what the committed matrices give
    assert "ch4_cpu_order2_8b_20261218 | 8 | 0.452 |" in capsys.readouterr().out  # the audit's 0.45


def test_check_fails_on_a_csv_that_differs(script, tmp_path):
    bad = tmp_path / "g.csv"
    bad.write_text((RESULTS / "ch4_reuse_gini_20261225.csv").read_text().replace("0.0,0.875", "0.0,0.876", 1))
    assert script.main(["--check", "--out", str(bad)]) == 1
