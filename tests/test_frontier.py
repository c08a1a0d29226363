"""The frontier fit of jaxprior.reward.frontier on hand-made policies whose answer is known, and the script
scripts/ch2/frontier.py on the committed chapter-2 records (cost: ~1 s for the fits, ~5 s for the script's
matplotlib figure on 2 cores)."""

import json

import numpy as np
import pytest

from jaxprior.reward import frontier


def test_fit_line_recovers_a_line_and_a_constant_x():
    x = np.array([0.0, 1.0, 2.0, 3.0])
    a, b = frontier.fit_line(x, 2.0 + 3.0 * x)
    assert a == pytest.approx(2.0) and b == pytest.approx(3.0)
    assert frontier.fit_line([1.0, 1.0], [4.0, 6.0]) == (5.0, 0.0)
    assert frontier.fit_line([], []) is None


def test_compare_at_a_parallel_line_one_below():
    rng = np.random.default_rng(0)
    tx, px = rng.uniform(0, 1, 12), rng.uniform(0.2, 1.5, 12)
    cmp = frontier.compare_at(tx, 2.0 + 3.0 * tx, px, 1.0 + 3.0 * px, n=200)
    lo, hi = cmp["support"]
    assert lo == pytest.approx(max(tx.min(), px.min())) and hi == pytest.approx(min(tx.max(), px.max()))
    assert len(cmp["points"]) == 3
    for p in cmp["points"]:  # noise-free: every resample refits the same two lines
        assert p["diff"] == pytest.approx(-1.0)
        assert p["ci"] == pytest.approx([-1.0, -1.0])
        assert p["below"] is True


def test_compare_at_noisy_equal_lines_is_not_resolved_and_above_is_false():
    rng = np.random.default_rng(1)
    tx, px = rng.uniform(0, 1, 30), rng.uniform(0, 1, 30)
    same = frontier.compare_at(tx, tx + rng.normal(0, 0.5, 30), px, px + rng.normal(0, 0.5, 30), at=[0.5], n=500)
    assert same["points"][0]["below"] is None and same["points"][0]["ci"][0] < 0 < same["points"][0]["ci"][1]
    above = frontier.compare_at(tx, tx, px, px + 2.0, at=[0.5], n=100)
    assert above["points"][0]["below"] is False and above["points"][0]["diff"] == pytest.approx(2.0)


def test_compare_at_refuses_to_extrapolate():
    cmp = frontier.compare_at([0.0, 0.5, 1.0], [1, 2, 3], [2.0, 3.0], [0, 0], n=10)
    assert cmp["support"] is None and cmp["points"] == []
    inside = frontier.compare_at([0.0, 1.0], [0, 1], [0.5, 2.0], [0, 0], at=[0.2, 0.7, 1.5], n=10)
    assert [p["x"] for p in inside["points"]] == [0.7]  # 0.2 and 1.5 lie outside the common range 0.5-1.0


def _summary(tmp_path, name, finals, iqr=True):
    data = {"config": {"seeds": [3, 4], "ppo": {"total_env_steps": 100}, "operators": 2, "dataset_seed": 0,
                       "calibration": "thesis", "frames_per_step": 5}, "finals": finals}
    if iqr:
        data["expert_iqr"] = {"Avg. Torque (in %)": [20, 30], "Avg. Power (in %)": [10, 20],
                              "Avg. Fuel Consumption (in %)": [3, 5], "Total Infractions": [0, 1]}
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def _final(goal, inf, torque=25.0, power=25.0, fuel=2.0, success=0.0):
    return {"engine_torque_avg_pct": torque, "engine_avg_power_pct": power, "fuel_rate_avg_lph": fuel,
            "total_infractions": inf, "final_goal_distance": goal, "success_rate": success}


def test_load_records_seeds_budget_iqr_distance_and_dedupe(tmp_path):
    path = _summary(tmp_path, "a.json", {"task": [_final(1.0, 5.0), _final(2.0, 3.0, torque=35.0)]})
    recs = frontier.load_records(path, label="A")
    assert [r["seed"] for r in recs] == [3, 4] and recs[0]["budget"] == 100 and recs[0]["label"] == "A"
    assert recs[0]["torque_iqr_distance"] == 0.0 and recs[1]["torque_iqr_distance"] == pytest.approx(5.0)
    assert recs[0]["power_iqr_distance"] == pytest.approx(5.0) and recs[0]["fuel_iqr_distance"] == pytest.approx(1.0)
    no_iqr = frontier.load_records(_summary(tmp_path, "b.json", {"task": [_final(1.0, 5.0)]}, iqr=False))
    assert np.isnan(no_iqr[0]["torque_iqr_distance"])
    kept, dropped = frontier.dedupe(recs + no_iqr)
    assert len(kept) == 2 and dropped == [(str(tmp_path / "b.json"), str(path))]


def test_load_records_refuses_a_table_of_means(tmp_path):
    (tmp_path / "means.json").write_text(json.dumps({"direction_checks": []}))
    with pytest.raises(frontier.FrontierInputError, match="no 'finals'"):
        frontier.load_records(tmp_path / "means.json")


def test_script_on_committed_records(tmp_path):
    from scripts.ch2 import frontier as script

    assert script.main([str(tmp_path / "pl"), "--committed", "paper-literal", "--resamples", "20"]) == 0
    result = json.loads((tmp_path / "pl.json").read_text())
    assert result["n_policies"] == {"dynamic": 5, "dynamic_safety": 5, "safety": 5, "task": 5}
    assert {"final_goal_distance", "success_rate"} == set(result["comparisons"])
    rows = (tmp_path / "pl.csv").read_text().splitlines()
    assert len(rows) == 21 and (tmp_path / "pl.png").stat().st_size > 0 and "frontier" in (tmp_path / "pl.md").read_text()
    assert script.main([str(tmp_path / "x"), str(tmp_path / "missing.json")]) == 2
