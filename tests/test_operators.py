"""Simulated operator population, sessions, make_dataset and command-file driving (thesis §2.2.3).

CPU-sized: one compiled population run (6 operators, sessions capped at 400 steps) is shared by the
tests through a module fixture; make_dataset reuses the same compiled shapes.
"""

import json
import pathlib

import numpy as np
import jax
import pytest

import experiments
from jaxprior.reward import cli
from jaxprior.reward import dataset as ds
from jaxprior.reward import operators as op
from jaxprior.envs.excavator import events

XLA_OPTIMISED = True  # MJX physics runs ~14x slower at XLA's level 0 (tests/conftest.py)

N_OPS = 6
MAX_STEPS = 600  # the calibrated experts drive at a quarter of the joint rates: skill-1 sessions last 370-510 steps
SKILLS = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: Table 2.6's expert column: torque %, power %, fuel (L/h; the engine module says why not %).
THESIS_EXPERT_RANGES = {"engine_torque_avg_pct": (24.0, 34.0), "engine_avg_power_pct": (10.0, 20.0),
                        "fuel_rate_avg_lph": (3.0, 5.0)}


def _totals(runs, i):
    length = runs["length"][i]
    return {c: int(runs[c][i, :length].sum()) for c in events.COUNTERS}


@pytest.fixture(scope="module")
def runs():
    params = op.sample_population(N_OPS, 3, skill=SKILLS)
    return params, op.run_sessions(params, jax.random.key(7), max_steps=MAX_STEPS)


def test_sample_population_monotone_and_seeded():
    a = op.sample_population(40, 5)
    b = op.sample_population(40, 5)
    c = op.sample_population(40, 6)
    for f in ("skill", "clearance_m", "reaction_lag", "patience_steps"):
        np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    assert not np.array_equal(np.asarray(a.skill), np.asarray(c.skill))
    s = np.asarray(a.skill)
    assert np.all((s >= 0) & (s <= 1))
    assert np.all(np.asarray(a.patience_steps) <= ds.MAX_STEPS)
    # without jitter every parameter is a monotone function of skill, towards the expert end
    grid = op.sample_population(5, 0, skill=np.linspace(0, 1, 5), skill_noise=0.0)
    for name, (novice, expert) in op.PARAMETER_RANGES.items():
        v = np.asarray(getattr(grid, name))
        np.testing.assert_allclose(v[[0, -1]], [min(novice, op.LAG_BUFFER - 1), expert], rtol=1e-5)
        d = np.diff(v) * np.sign(expert - novice)
        assert np.all(d > 0), name
    # the skill curve: the dynamic parameters are half way to the expert at skill 1/4, the route at 1/2
    for name, (novice, expert) in op.PARAMETER_RANGES.items():
        at = 0.25 if op.SKILL_CURVE.get(name, 1.0) == 0.5 else 0.5
        half = np.asarray(getattr(op.sample_population(1, 0, skill=at, skill_noise=0.0), name))[0]
        assert half == pytest.approx(min(novice + (expert - novice) / 2, op.LAG_BUFFER - 1), rel=1e-5), name
    # the uncalibrated population: the earlier ranges, every parameter linear in skill
    old = op.sample_population(1, 0, skill=0.5, skill_noise=0.0, calibration="uncalibrated")
    for name, (novice, expert) in op.UNCALIBRATED_PARAMETER_RANGES.items():
        assert float(getattr(old, name)[0]) == pytest.approx((novice + expert) / 2, rel=1e-5), name
    assert op.UNCALIBRATED_PARAMETER_RANGES["speed"] == (0.7, 0.4) and op.PARAMETER_RANGES["speed"] == (0.8, 0.25)
    with pytest.raises(ValueError, match="calibration"):
        op.sample_population(3, 0, calibration="vortex")
    with pytest.raises(ValueError, match="skill"):
        op.sample_population(3, 0, skill=[0.5, 1.5, 0.2])


def test_skill_orders_scores_and_infractions(runs):
    _, r = runs
    scores = np.array([events.score(_totals(r, i)) for i in range(N_OPS)])
    skilled, unskilled = scores[:3], scores[3:]
    assert skilled.mean() >= unskilled.mean() + 10.0, scores
    # expert-level operators: no or few infractions, and they reach the goal
    for i in range(3):
        assert events.is_expert(scores[i]), (i, _totals(r, i))
        last = r["length"][i] - 1
        assert r["success"][i, last] == 1.0
    # low-clearance operators hit something on the course
    for i in range(3, N_OPS):
        t = _totals(r, i)
        assert t["equipment_collisions"] > 0, t
    # the low-clearance plan sends the bucket below the top of the poles, the careful one stays above
    lo = min(r["bucket_height_m"][i, : r["length"][i]].min() for i in range(3, N_OPS))
    assert lo < 1.8


def test_the_datasets_own_experts_average_in_the_thesis_expert_ranges_and_novices_exceed_them(runs):
    """Table 2.6's expert column on sessions of the real operator code and engine (the default calibration), on
    operators no one picked: the experts of the committed 200-operator calibrated dataset
    (``docs/results/ch2_calibrated_dataset.json``, ``make_dataset(operators=200, seed=0)``) at six evenly spaced
    ranks of their skill, from the least to the most skilled, redrawn with all their parameters
    (``sample_population(200, 0)``) and run again with new session noise. Those the Table 2.2 score still calls
    experts average inside each range; the skill-0 novices of the module fixture exceed every upper bound. Reuses
    the fixture's compiled runner (same shapes)."""
    _, novices = runs
    path = pathlib.Path(__file__).resolve().parents[1] / "docs" / "results" / "ch2_calibrated_dataset.json"
    record = json.loads(path.read_text())["calibrated"]
    experts = sorted((r["skill"], int(r["id"].split("_")[1])) for r in record["sessions_list"] if r["expert"])
    ranks = [int(round(q)) for q in np.linspace(0, len(experts) - 1, N_OPS)]
    population = op.sample_population(record["sessions"], 0)
    params = jax.tree.map(lambda x: x[np.asarray([experts[k][1] for k in ranks])], population)
    np.testing.assert_allclose(np.asarray(params.skill), [experts[k][0] for k in ranks], rtol=1e-6)  # as it drew them
    r = op.run_sessions(params, jax.random.key(8), max_steps=MAX_STEPS)
    last = r["length"] - 1
    still = [i for i in range(N_OPS) if events.is_expert(events.score(_totals(r, i)))]
    assert len(still) >= 4, [events.score(_totals(r, i)) for i in range(N_OPS)]
    for key, (lo, hi) in THESIS_EXPERT_RANGES.items():
        avg = float(np.mean([r[key][i, last[i]] for i in still]))
        assert lo <= avg <= hi, (key, avg, [float(r[key][i, last[i]]) for i in still])
        for i in range(3, N_OPS):  # the novices of the fixture
            assert novices[key][i, novices["length"][i] - 1] > hi, (key, i)


def test_session_lengths_and_masking(runs):
    params, r = runs
    L = r["length"]
    assert np.all(L >= ds.MIN_STEPS) and np.all(L <= min(MAX_STEPS, ds.MAX_STEPS))
    assert np.all(L <= np.asarray(params.patience_steps))
    for i in range(N_OPS):
        v = r["valid"][i]
        assert v[: L[i]].all() and not v[L[i] :].any()
        ended_at_goal = r["success"][i, L[i] - 1] == 1.0
        # a session ends at the goal or at its cap, never earlier
        assert ended_at_goal or L[i] == min(MAX_STEPS, int(params.patience_steps[i]))
        if L[i] > ds.MIN_STEPS:
            assert not (r["success"][i, : L[i] - 1] == 1.0).any()
        assert np.all(r["action"][i, L[i] :] == 0.0)
        assert np.all(np.abs(r["action"][i, : L[i]]) <= 1.0)


def test_reproducible_under_seed(runs):
    params, r = runs
    again = op.run_sessions(params, jax.random.key(7), max_steps=MAX_STEPS)
    np.testing.assert_array_equal(again["length"], r["length"])
    np.testing.assert_array_equal(again["bucket_goal_distance"], r["bucket_goal_distance"])
    # the seed matters: make_dataset with another seed draws other operators


def test_make_dataset_files_load_and_agree(tmp_path, capsys):
    out = tmp_path / "sessions"
    # through the `reward make-dataset` verb (make_dataset underneath), which prints the summary
    rc = cli.main(["make-dataset", "--out", str(out), "--operators", str(N_OPS), "--seed", "11",
                   "--max-steps", str(MAX_STEPS), "--no-progress"], experiments.presets("reward"))
    assert rc == 0
    text = capsys.readouterr().out
    assert f"{N_OPS} sessions" in text and "experts" in text
    data = ds.load_dataset(out)
    assert len(data.ids) == N_OPS
    meta = json.loads((out / "operators.json").read_text())
    assert meta["calibration"] == op.DEFAULT_CALIBRATION == "thesis"  # what reward train's check_population reads
    assert meta["engine"]["idle_rpm"] == op.engine_params().idle_rpm and meta["parameter_ranges"]["speed"] == [0.8, 0.25]
    for name in ("fig_2_6.png", "fig_2_7.png", "fig_2_7_pearson.json"):  # the dataset figures (thesis §2.2.3)
        assert (out / name).stat().st_size > 0 and name in text
    index = ds.load_index(out / ds.INDEX_FILE)
    for sid, row in index.items():
        session = ds.load_session(out / f"{sid}.csv")
        assert row.steps == session.steps
        for c in events.COUNTERS:
            assert row.counts[c] == int(session[c].sum())
        assert row.score == pytest.approx(events.score(session.counter_totals()))
        # the instantaneous power column carries the env's engine_power_kw, a positive power
        assert np.all(session["current_power_kw"] > 0)
        assert np.all(np.diff(session["fuel_used_l"]) >= 0)
        assert np.all(np.diff(session["time_s"]) > 0)
    assert f"{len(data.expert_ids)} experts" in text


def test_drive_from_commands_writes_session_and_rejects_bad_lines(tmp_path):
    cmd = tmp_path / "drive.txt"
    cmd.write_text(
        "# lift the boom, then swing right while lowering\n"
        "40 0.0 0.8 0.0 0.0\n"
        "\n"
        "60 -0.6 0.0 0.0 0.0   # swing\n"
        "1,0,-0.5,0,0\n",
        encoding="utf-8",
    )
    session = op.drive_from_commands(cmd, tmp_path / "me", "me_001")
    assert session.steps == 101
    assert set(ds.SESSION_COLUMNS) <= set(session.columns)
    np.testing.assert_allclose(session["setpoint_boom"][:40], 0.8)
    np.testing.assert_allclose(session["setpoint_swing"][40:100], -0.6)
    # the boom went up during the first segment, then the swing moved right (negative angle)
    assert session["joint_boom_rad"][39] > session["joint_boom_rad"][0] + 0.1
    assert session["joint_swing_rad"][99] < session["joint_swing_rad"][40] - 0.2
    row = ds.summarize("me_001", session)
    assert row.steps == 101
    bad = tmp_path / "bad.txt"
    bad.write_text("50 0 0 0 0\n10 0.0 1.5 0 0\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"bad\.txt: line 2: boom set-point 1.5"):
        op.drive_from_commands(bad, tmp_path / "me", "bad")
    with pytest.raises(ValueError, match=r"<lines>: line 1: expected 5 fields"):
        op.parse_commands(["50 0 0 0"])
    with pytest.raises(ValueError, match="at least 48"):
        op.parse_commands(["10 0 0 0 0"])


def test_make_dataset_drops_a_diverged_session(tmp_path, monkeypatch, capsys):
    """A session flagged by the env's physics_failure guard is not written and is reported."""
    real = op.run_sessions

    def flagged(*args, **kwargs):
        runs = dict(real(*args, **kwargs))
        pf = np.zeros_like(np.asarray(runs["physics_failure"]))
        pf[1, 3] = 1.0
        runs["physics_failure"] = pf
        return runs

    monkeypatch.setattr(op, "run_sessions", flagged)
    data = op.make_dataset(tmp_path / "s", operators=N_OPS, seed=11, max_steps=MAX_STEPS, progress=False)
    assert "operator_001" not in data.ids and len(data.ids) == N_OPS - 1
    assert not (tmp_path / "s" / "operator_001.csv").exists()
    assert json.loads((tmp_path / "s" / "operators.json").read_text())["dropped_physics_failure"] == ["operator_001"]
    assert "operator_001" in capsys.readouterr().err
