"""Tests of jaxprior.reward.dataset: file format round trip, rejection of bad files, index checks,
Table 2.2 scores and the expert split."""

import csv
from pathlib import Path

import numpy as np
import pytest

from jaxprior.reward import dataset
from synthetic_operators import write_synthetic_dataset
from jaxprior.envs.excavator import events


def _columns(steps=60, seed=0, counts=None):
    """Valid in-memory session columns; ``counts`` = {counter: total} placed at the first steps."""
    rng = np.random.default_rng(seed)
    cols = {name: rng.uniform(0.0, 50.0, steps) for name in dataset.FEATURE_COLUMNS}
    cols["bucket_goal_distance"] = np.linspace(10.2, 0.3, steps)
    for name in events.COUNTERS:
        inc = np.zeros(steps, np.int64)
        inc[: (counts or {}).get(name, 0)] = 1
        cols[name] = inc
    return cols


def _write_valid(tmp_path, sid="s1", **kw):
    cols = _columns(**kw)
    path = dataset.write_session(tmp_path, sid, cols)
    dataset.write_index(tmp_path, [dataset.summarize(sid, cols)])
    return path, cols


def _edit_cell(path: Path, column: str, row: int, value: str):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    rows[row + 1][rows[0].index(column)] = value
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)


def _drop_column(path: Path, column: str):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    j = rows[0].index(column)
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows([r[:j] + r[j + 1 :] for r in rows])


def _raises_naming(fn, *parts):
    with pytest.raises(dataset.DatasetError) as info:
        fn()
    message = str(info.value)
    for part in parts:
        assert str(part) in message, f"{part!r} not in {message!r}"
    return message


# ----------------------------------------------------------------------------------------------------


def test_session_round_trip_is_exact(tmp_path):
    cols = _columns(steps=123, seed=3, counts={"poles_touched": 2, "balls_knocked": 1})
    cols["fuel_used_l"] = np.cumsum(np.full(123, 1.0 / 3.0))  # values without a short decimal form
    cols["track_pressure_fl_kpa"] = np.linspace(40.0, 41.0, 123)  # an optional extra Table 2.1 column
    path = dataset.write_session(tmp_path, "op-7.a", cols)
    assert path == tmp_path / "op-7.a.csv"
    s = dataset.load_session(path)
    assert s.session_id == "op-7.a" and s.steps == 123 and s.path == path
    # step and time_s were filled in by the writer: 0..T-1 and step / 60
    np.testing.assert_array_equal(s["step"], np.arange(123))
    np.testing.assert_array_equal(s["time_s"], np.arange(123) / 60.0)
    for name, values in cols.items():
        np.testing.assert_array_equal(s[name], values)  # bit-exact floats, integer counters
        assert s[name].dtype == (np.int64 if name in events.COUNTERS else np.float64)
    assert s.counter_totals()["poles_touched"] == 2
    assert s.features().shape == (123, 3)
    with pytest.raises(dataset.DatasetError, match="no_such_column"):
        s["no_such_column"]


def test_dataset_round_trip_and_index(tmp_path):
    rows = []
    spec = {"a": {}, "b": {"barrels_knocked": 5}, "c": {"poles_touched": 3, "environment_collisions": 4}}
    for i, (sid, counts) in enumerate(spec.items()):
        cols = _columns(steps=48 + 100 * i, seed=i, counts=counts)
        dataset.write_session(tmp_path, sid, cols)
        rows.append(dataset.summarize(sid, cols))
    dataset.write_index(tmp_path, rows)
    with open(tmp_path / "index.csv", newline="") as f:
        header = next(csv.reader(f))
    assert tuple(header) == dataset.INDEX_COLUMNS
    ds = dataset.load_dataset(tmp_path)
    assert ds.ids == ("a", "b", "c")
    assert ds.expert_ids == ("a", "c") and ds.novice_ids == ("b",)  # b: 5 x -5 = -25, not > -25
    assert [ds.index[i].steps for i in ds.ids] == [48, 148, 248]
    assert ds.index["c"].score == -6.0 and ds.index["c"].counts["environment_collisions"] == 4
    assert ds["b"].steps == 148


def test_scores_follow_table_2_2(tmp_path):
    table_2_2 = {
        "balls_knocked": -2, "barrels_knocked": -5, "barrels_touched": -2, "equipment_collisions": -5,
        "poles_fell": -5, "poles_touched": -2, "environment_collisions": 0,
    }
    rows = []
    for name, penalty in table_2_2.items():
        for n in (1, 3):
            cols = _columns(counts={name: n})
            sid = f"{name}_{n}"
            dataset.write_session(tmp_path, sid, cols)
            row = dataset.summarize(sid, cols)
            assert row.score == penalty * n
            rows.append(row)
    cols = _columns(counts={"barrels_knocked": 30})  # -150 floored at -100
    dataset.write_session(tmp_path, "floor", cols)
    rows.append(dataset.summarize("floor", cols))
    assert rows[-1].score == -100.0 and not rows[-1].expert
    mixed = _columns(counts={"balls_knocked": 2, "poles_fell": 1, "barrels_touched": 3, "equipment_collisions": 2})
    assert dataset.summarize("m", mixed).score == -2 * 2 - 5 - 2 * 3 - 5 * 2
    # the expert threshold is strict: -24 is an expert, -25 is not
    assert dataset.summarize("e", _columns(counts={"poles_touched": 12})).expert
    assert not dataset.summarize("n", _columns(counts={"barrels_knocked": 5})).expert
    dataset.write_index(tmp_path, rows)
    ds = dataset.load_dataset(tmp_path)
    assert ds.index["barrels_knocked_3"].score == -15.0 and ds.index["environment_collisions_3"].score == 0.0


# Each case: (column to damage, how, text the message must contain besides the file path).
BAD_SESSION_CASES = [
    ("fuel_used_l", "drop", "fuel_used_l"),
    ("engine_torque_nm", "nan", "engine_torque_nm"),
    ("bucket_height_m", "inf", "bucket_height_m"),
    ("engine_rpm_pct", "text", "engine_rpm_pct"),
    ("poles_touched", "-1", "poles_touched"),
    ("balls_knocked", "0.5", "balls_knocked"),
    ("step", "7", "step"),
    ("time_s", "0", "time_s"),
]


@pytest.mark.parametrize("column,how,needle", BAD_SESSION_CASES)
def test_bad_session_file_is_rejected_naming_file_and_column(tmp_path, column, how, needle):
    path, _ = _write_valid(tmp_path)
    if how == "drop":
        _drop_column(path, column)
    else:
        value = {"nan": "nan", "inf": "inf", "text": "fast"}.get(how, how)
        _edit_cell(path, column, 5, value)
    _raises_naming(lambda: dataset.load_session(path), path, needle)
    _raises_naming(lambda: dataset.load_dataset(tmp_path), path, needle)


@pytest.mark.parametrize("steps", [47, 2001])
def test_session_length_outside_48_to_2000_is_rejected(tmp_path, steps):
    cols = _columns(steps=steps)
    _raises_naming(lambda: dataset.write_session(tmp_path, "x", cols), tmp_path / "x.csv", "step", str(steps))
    # a file written by someone else is rejected by the loader the same way
    header = list(dataset.SESSION_COLUMNS)
    with open(tmp_path / "x.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for t in range(steps):
            w.writerow([t, t / 60] + [1.0] * (len(header) - 2))
    _raises_naming(lambda: dataset.load_session(tmp_path / "x.csv"), tmp_path / "x.csv", "step", str(steps))


def test_boundary_lengths_are_accepted(tmp_path):
    for steps in (48, 2000):
        assert dataset.load_session(dataset.write_session(tmp_path, f"s{steps}", _columns(steps=steps))).steps == steps


def test_ragged_row_and_empty_file_are_rejected(tmp_path):
    path, _ = _write_valid(tmp_path)
    lines = path.read_text().splitlines()
    lines[3] = ",".join(lines[3].split(",")[:-2])
    path.write_text("\n".join(lines) + "\n")
    _raises_naming(lambda: dataset.load_session(path), path, "line 4", "environment_collisions")
    path.write_text("")
    _raises_naming(lambda: dataset.load_session(path), path, "empty")


def test_writer_rejects_what_the_loader_would(tmp_path):
    cols = _columns()
    cols["fuel_rate_avg_lph"] = cols["fuel_rate_avg_lph"].copy()
    cols["fuel_rate_avg_lph"][3] = np.nan
    _raises_naming(lambda: dataset.write_session(tmp_path, "w", cols), "w.csv", "fuel_rate_avg_lph")
    cols = _columns()
    cols["idle_time_s"] = cols["idle_time_s"][:-1]
    _raises_naming(lambda: dataset.write_session(tmp_path, "w", cols), "w.csv", "idle_time_s")
    cols = _columns()
    del cols["bucket_goal_distance"]
    _raises_naming(lambda: dataset.write_session(tmp_path, "w", cols), "w.csv", "bucket_goal_distance")
    assert not (tmp_path / "w.csv").exists()


@pytest.mark.parametrize(
    "column,value",
    [("steps", "61"), ("poles_touched", "1"), ("score", "-2"), ("expert", "0")],
)
def test_index_disagreeing_with_session_is_rejected(tmp_path, column, value):
    _write_valid(tmp_path)  # 60 steps, no infractions: score 0, expert 1
    index = tmp_path / "index.csv"
    _edit_cell(index, column, 0, value)
    _raises_naming(lambda: dataset.load_dataset(tmp_path), index, column)


def test_index_columns_must_be_exact(tmp_path):
    _write_valid(tmp_path)
    index = tmp_path / "index.csv"
    original = index.read_text()
    _drop_column(index, "barrels_touched")
    _raises_naming(lambda: dataset.load_dataset(tmp_path), index, "barrels_touched")
    index.write_text(original.replace("session_id,", "session_id,operator_name,", 1).replace("\ns1,", "\ns1,bob,", 1))
    _raises_naming(lambda: dataset.load_dataset(tmp_path), index, "operator_name")


def test_missing_and_unlisted_session_files_are_rejected(tmp_path):
    path, cols = _write_valid(tmp_path)
    dataset.write_session(tmp_path, "stray", cols)
    _raises_naming(lambda: dataset.load_dataset(tmp_path), tmp_path / "index.csv", "session_id", tmp_path / "stray.csv")
    (tmp_path / "stray.csv").unlink()
    path.unlink()
    _raises_naming(lambda: dataset.load_dataset(tmp_path), tmp_path / "index.csv", "session_id", path)


def test_write_index_checks_given_score_and_duplicates(tmp_path):
    row = dataset.summarize("s1", _columns(counts={"poles_fell": 1})).as_dict()
    _raises_naming(lambda: dataset.write_index(tmp_path, [{**row, "score": 0.0}]), "index.csv", "score")
    _raises_naming(lambda: dataset.write_index(tmp_path, [row, row]), "index.csv", "session_id", "s1")
    bare = {k: v for k, v in row.items() if k not in ("score", "expert")}
    dataset.write_index(tmp_path, [bare])  # score and expert are computed when left out
    assert dataset.load_index(tmp_path / "index.csv")["s1"].score == -5.0


def test_split_experts_follows_the_thesis_protocol(tmp_path):
    ds = write_synthetic_dataset(tmp_path, n_expert=7, n_novice=5, steps=(48, 80), seed=2)
    assert len(ds.expert_ids) == 7 and len(ds.novice_ids) == 5
    split = dataset.split_experts(ds, n_train=5, seed=0)
    assert len(split.train) == 5 and len(split.heldout) == 2
    assert set(split.train) | set(split.heldout) == set(ds.expert_ids)
    assert not set(split.train) & set(split.heldout)
    assert set(split.novices) == set(ds.novice_ids)
    assert split.evaluation == split.heldout + split.novices
    assert dataset.split_experts(ds, 5, seed=0) == split  # deterministic
    assert len({dataset.split_experts(ds, 5, seed=s).train for s in range(8)}) > 1  # the seed matters
    with pytest.raises(dataset.DatasetError, match="expert"):
        dataset.split_experts(ds, n_train=8)


def test_synthetic_operators_differ_as_intended(tmp_path):
    ds = write_synthetic_dataset(tmp_path, n_expert=3, n_novice=3, steps=(300, 400), seed=5)
    for sid in ds.expert_ids:
        assert ds.index[sid].score > events.EXPERT_THRESHOLD
    for sid in ds.novice_ids:
        assert ds.index[sid].score <= events.EXPERT_THRESHOLD
    power = {sid: ds[sid]["engine_avg_power_pct"][-1] for sid in ds.ids}
    assert max(power[s] for s in ds.expert_ids) < min(power[s] for s in ds.novice_ids)


def test_at_rate_merges_rows_as_a_slower_agent_sees_them():
    """Counters summed over each block of k rows, states read at its last row, a short last block kept."""
    cols = _columns(steps=62, counts={"poles_touched": 3, "balls_knocked": 1})
    cols["step"], cols["time_s"] = np.arange(62), np.arange(62) / 60.0
    cols["bucket_self_contact"] = np.r_[np.zeros(60), 1.0, 1.0]
    s = dataset.Session("s", cols)
    assert s.at_rate(1) is s
    r = s.at_rate(5)
    assert r.steps == 13 and list(r["step"]) == list(range(13))
    ends = [4, 9, 14, 19, 24, 29, 34, 39, 44, 49, 54, 59, 61]
    np.testing.assert_array_equal(r["time_s"], cols["time_s"][ends])
    np.testing.assert_array_equal(r.features(), s.features()[ends])
    np.testing.assert_array_equal(r["poles_touched"][:2], [3, 0])  # rows 0-2 fall into the first block
    assert r.counter_totals() == s.counter_totals() and r["bucket_self_contact"][-1] == 2
    np.testing.assert_array_equal(r["bucket_goal_distance"], cols["bucket_goal_distance"][ends])
    with pytest.raises(ValueError, match="positive integer"):
        s.at_rate(0)
