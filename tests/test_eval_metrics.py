"""Atari 100k metrics (thesis ch. 3, Table 3.1; Agarwal et al. 2021): tables, estimators, CSV, CLI.

rliable is used here only as an independent reference implementation to cross-check against.
"""

import json

import numpy as np
import pytest

from jaxprior.eval import atari_scores
from jaxprior import metrics_cli
from jaxprior.eval import metrics
from jaxprior.eval import plots

GAMES = atari_scores.GAMES

# Per-run test scores of IRIS (5 seeds per game), public in the IRIS repository
# (eloialonso/iris, results/data/IRIS.json, Micheli et al. 2023); used to check that our run-level
# IQM / optimality gap reproduce the printed IRIS row of Table 3.1.
IRIS_RUNS = {
    "Alien": [368.7, 452.5, 437.2, 331.7, 510], "Amidar": [196.0, 126, 164.9, 162.9, 65.1],
    "Assault": [1481.3, 928.1, 1121.8, 1556.0, 2534.8], "Asterix": [762.5, 1114, 1082, 716.5, 593],
    "BankHeist": [42.2, 48.8, 68.4, 46.4, 59.6], "BattleZone": [16990, 14570, 11300, 10070, 12440],
    "Boxing": [86.2, 49.3, 55.8, 83.5, 75.5], "Breakout": [104.6, 85.6, 69.7, 70.3, 88.1],
    "ChopperCommand": [1150, 1276, 1659, 2162, 1578], "CrazyClimber": [64101, 66127, 62740, 77066, 26587],
    "DemonAttack": [905, 2011.9, 2888.5, 2613.4, 1753], "Freeway": [30.9, 31.5, 30.5, 30.8, 31.6],
    "Frostbite": [274.3, 250.0, 295, 250, 226.3], "Gopher": [2987.2, 2476.8, 3110.4, 1171.4, 1434.8],
    "Hero": [6916.2, 6933.9, 6740.6, 7881.6, 6714.7], "Jamesbond": [487.5, 394, 486, 464, 482],
    "Kangaroo": [2249, 732, 750, 90, 370], "Krull": [6047.4, 7364.8, 4980.6, 6006.3, 8683],
    "KungFuMaster": [7301, 15949, 34406, 14372, 36771], "MsPacman": [1251.6, 941.5, 590.3, 770.8, 1441.1],
    "Pong": [19.3, 18.5, 16.6, 6.2, 12.4], "PrivateEye": [100, 100, 100, 100, 100],
    "Qbert": [853, 575, 790.2, 1027.2, 483.2], "RoadRunner": [11355, 2033, 17106, 7614, 9965],
    "Seaquest": [752.2, 855.8, 691, 386, 621.6], "UpNDown": [3793, 5367.5, 2943.7, 3637.9, 1988.9],
}


def _random_hns(seed=0, runs=5, games=26):
    rng = np.random.default_rng(seed)
    # heavy-tailed like Atari HNS: many games near 0, a few far above human
    return rng.lognormal(mean=-1.0, sigma=1.2, size=(runs, games)) - 0.05


def _write_csv(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------------------------------- tables


def test_table_3_1_known_values():
    assert len(GAMES) == 26 and len(set(GAMES)) == 26
    assert atari_scores.RANDOM["Pong"] == -20.7 and atari_scores.HUMAN["Pong"] == 14.6
    assert atari_scores.RANDOM["Freeway"] == 0.0 and atari_scores.HUMAN["Freeway"] == 29.6
    assert atari_scores.HUMAN["PrivateEye"] == 69571.3 and atari_scores.RANDOM["CrazyClimber"] == 10780.5
    assert atari_scores.HUMAN["Seaquest"] == 42054.7 and atari_scores.RANDOM["BattleZone"] == 2360.0
    assert atari_scores.PUBLISHED["DART"]["Boxing"] == 83.0 and atari_scores.PUBLISHED["DART"]["KungFuMaster"] == 23744.3
    assert atari_scores.PUBLISHED["DreamerV3"]["CrazyClimber"] == 97190 and atari_scores.PUBLISHED["SPR"]["Pong"] == -5.4
    assert atari_scores.PUBLISHED["TWM"]["UpNDown"] == 15981.7 and atari_scores.PUBLISHED["IRIS"]["Breakout"] == 83.7
    assert all(atari_scores.HUMAN[g] > atari_scores.RANDOM[g] for g in GAMES)
    assert all(set(atari_scores.PUBLISHED[m]) == set(GAMES) for m in atari_scores.METHODS)
    # the documented misprint: printed 4046.2, the IRIS paper's run mean 9614.6
    assert atari_scores.published_scores("IRIS")["RoadRunner"] == 4046.2
    assert atari_scores.published_scores("IRIS", errata=True)["RoadRunner"] == pytest.approx(np.mean(IRIS_RUNS["RoadRunner"]))
    assert atari_scores.canonical_game("mspacman") == "MsPacman"
    with pytest.raises(KeyError, match="Alien"):
        atari_scores.canonical_game("Ms Pacman")


def test_dart_column_against_its_summary_row():
    """Median and #superhuman follow from the per-game means and reproduce the printed row exactly.

    Mean, IQM and OG do not: IQM/OG are run-level statistics (see the IRIS test below) and DART's
    runs are unpublished; the mean gap (1.057 vs 1.022) cannot come from run-level aggregation since
    the mean is linear — the column and the row come from different data. Pinned here so a
    transcription error in the column shows up.
    """
    agg = metrics.aggregates(metrics.published_matrix("DART", GAMES))
    printed = atari_scores.PUBLISHED_SUMMARY["DART"]
    assert round(agg["median"], 3) == printed["median"] == 0.790
    assert agg["superhuman"] == printed["superhuman"] == 9
    assert (round(agg["mean"], 3), round(agg["iqm"], 3), round(agg["optimality_gap"], 3)) == (1.057, 0.619, 0.433)
    assert (printed["mean"], printed["iqm"], printed["optimality_gap"]) == (1.022, 0.575, 0.458)


def test_other_columns_reproduce_their_per_game_statistics():
    spr = metrics.aggregates(metrics.published_matrix("SPR", GAMES))
    assert (round(spr["mean"], 3), round(spr["median"], 3), spr["superhuman"]) == (0.616, 0.396, 6)
    twm = metrics.aggregates(metrics.published_matrix("TWM", GAMES))
    assert (round(twm["mean"], 3), round(twm["median"], 3)) == (0.956, 0.505)
    iris = metrics.aggregates(metrics.published_matrix("IRIS", GAMES))
    assert round(iris["median"], 3) == 0.289 and iris["superhuman"] == 9
    fixed = metrics.human_normalized(np.asarray([[atari_scores.published_scores("IRIS", errata=True)[g] for g in GAMES]]), GAMES)
    assert round(float(metrics.aggregate_mean(fixed)), 3) == atari_scores.PUBLISHED_SUMMARY["IRIS"]["mean"] == 1.046


def test_iris_runs_reproduce_the_printed_iris_row():
    x = metrics.human_normalized(np.stack([IRIS_RUNS[g] for g in GAMES], axis=1), GAMES)
    assert x.shape == (5, 26)
    agg = metrics.aggregates(x)
    p = atari_scores.PUBLISHED_SUMMARY["IRIS"]
    for k in ("mean", "median", "iqm", "optimality_gap"):
        assert round(agg[k], 3) == p[k], k
    # exact fractional trimming would not match the published convention
    assert round(float(metrics.aggregate_iqm(x, fractional=True)), 3) != p["iqm"]


# ---------------------------------------------------------------------------------------------- estimators


def test_human_normalized_known_values():
    out = metrics.human_normalized({"Pong": [-20.7, 14.6, -3.05], "freeway": 29.6})
    np.testing.assert_allclose(out["Pong"], [0.0, 1.0, 0.5], atol=1e-12)
    assert out["Freeway"] == pytest.approx(1.0)
    arr = metrics.human_normalized(np.array([[227.8, 1719.5]]), ["Alien", "Amidar"])
    np.testing.assert_allclose(arr, [[0.0, 1.0]], atol=1e-12)
    x = metrics.human_normalized(np.array([[962.0]]), ["Alien"])
    assert x[0, 0] == pytest.approx((962.0 - 227.8) / (7127.7 - 227.8))
    with pytest.raises(ValueError, match="2 games"):
        metrics.human_normalized(np.zeros((3, 4)), ["Alien", "Pong"])


def test_aggregates_on_hand_made_matrices():
    x = np.array([[0.0, 1.0, 2.0, 3.0], [2.0, 1.0, 0.0, 5.0]])  # per-game means 1, 1, 1, 4
    assert metrics.aggregate_mean(x) == pytest.approx(1.75)
    assert metrics.aggregate_median(x) == pytest.approx(1.0)
    assert metrics.aggregate_iqm(x) == pytest.approx(1.5)  # sorted 0 0 | 1 1 2 2 | 3 5
    assert metrics.aggregate_iqm(x, fractional=True) == pytest.approx(1.5)  # n = 8: both conventions agree
    assert metrics.optimality_gap(x) == pytest.approx(2.0 / 8)
    assert metrics.optimality_gap(x, gamma=2.0) == pytest.approx((2 + 1 + 0 + 0 + 0 + 1 + 2 + 0) / 8)
    assert metrics.superhuman_count(x) == 4  # a game mean of exactly 1 counts
    assert metrics.superhuman_count(x - 1e-9) == 1
    # n = 5: floor(5/4) = 1 trimmed per end vs quartile weights 0.75 on the boundary scores
    y = np.array([[0.0], [1.0], [2.0], [10.0], [20.0]])
    assert metrics.aggregate_iqm(y) == pytest.approx(13.0 / 3)
    assert metrics.aggregate_iqm(y, fractional=True) == pytest.approx((0.75 * 1 + 2 + 0.75 * 10) / 2.5)
    # batched evaluation over a leading axis equals the loop
    b = np.stack([x, 2 * x, x - 1])
    np.testing.assert_allclose(metrics.aggregate_iqm(b), [metrics.aggregate_iqm(v) for v in b])
    np.testing.assert_allclose(metrics.aggregate_median(b), [metrics.aggregate_median(v) for v in b])
    with pytest.raises(ValueError, match="finite"):
        metrics.aggregate_mean(np.array([[np.nan, 1.0]]))


def test_bootstrap_contains_point_and_is_reproducible():
    x = _random_hns(3)
    point = metrics.aggregates(x)
    a = metrics.aggregate_intervals(x, reps=500, seed=7)
    b = metrics.aggregate_intervals(x, reps=500, seed=7)
    c = metrics.aggregate_intervals(x, reps=500, seed=8)
    assert a == b and a != c
    for k in metrics.AGGREGATES:
        lo, hi = a[k]
        assert lo <= point[k] <= hi, k
    assert a["iqm"][1] - a["iqm"][0] > 0
    # strata are games: with one run per game there is nothing to resample, the CI collapses
    one = x[:1]
    for k, (lo, hi) in metrics.aggregate_intervals(one, reps=200, seed=0).items():
        assert lo == pytest.approx(hi) == pytest.approx(metrics.aggregates(one)[k]), k


def test_point_estimates_and_cis_match_rliable():
    from rliable import library as rly
    from rliable import metrics as rm

    x = _random_hns(11)
    assert metrics.aggregate_iqm(x) == pytest.approx(rm.aggregate_iqm(x), abs=1e-12)
    assert metrics.optimality_gap(x) == pytest.approx(rm.aggregate_optimality_gap(x), abs=1e-12)
    assert metrics.aggregate_mean(x) == pytest.approx(rm.aggregate_mean(x), abs=1e-12)
    assert metrics.aggregate_median(x) == pytest.approx(rm.aggregate_median(x), abs=1e-12)

    ours = metrics.aggregate_intervals(x, reps=2000, seed=0)
    fn = lambda s: np.array([rm.aggregate_iqm(s), rm.aggregate_optimality_gap(s), rm.aggregate_median(s)])
    np.random.seed(0)  # rliable's stratified resampling draws from the global legacy generator
    _, ci = rly.get_interval_estimates({"x": x}, fn, reps=2000)
    for j, k in enumerate(("iqm", "optimality_gap", "median")):
        width = ci["x"][1, j] - ci["x"][0, j]
        assert width > 0
        assert abs(ours[k][0] - ci["x"][0, j]) < 0.2 * width, k
        assert abs(ours[k][1] - ci["x"][1, j]) < 0.2 * width, k


def test_probability_of_improvement_matches_rliable():
    from rliable import library as rly
    from rliable import metrics as rm

    rng = np.random.default_rng(5)
    x = rng.integers(0, 6, size=(5, 26)).astype(float)  # small integers: many ties
    y = rng.integers(0, 5, size=(7, 26)).astype(float)
    y[:, 0] = x[:5, 0].mean()
    p = float(metrics.probability_of_improvement(x, y))
    assert p == pytest.approx(rm.probability_of_improvement(x, y), abs=1e-12)
    assert p + float(metrics.probability_of_improvement(y, x)) == pytest.approx(1.0)
    assert float(metrics.probability_of_improvement(x, x)) == pytest.approx(0.5)
    # an increasing affine map per game (raw -> HNS) leaves it unchanged
    assert float(metrics.probability_of_improvement(3 * x + 1, 3 * y + 1)) == pytest.approx(p)

    point, lo, hi = metrics.probability_of_improvement_ci(x, y, reps=1000, seed=0)
    assert point == p and lo <= p <= hi
    np.random.seed(0)
    _, ci = rly.get_interval_estimates(
        {"xy": [x, y]}, lambda a, b: np.array([rm.probability_of_improvement(a, b)]), reps=400
    )
    width = ci["xy"][1, 0] - ci["xy"][0, 0]
    assert abs(lo - ci["xy"][0, 0]) < 0.2 * width and abs(hi - ci["xy"][1, 0]) < 0.2 * width


def test_performance_profile_matches_rliable():
    from rliable import library as rly

    x = _random_hns(2)
    taus = np.linspace(0.0, 3.0, 31)
    taus_out, prof, lo, hi = metrics.performance_profile_ci(x, taus, reps=1000, seed=0)
    np.random.seed(0)
    profiles, cis = rly.create_performance_profile({"x": x}, taus, reps=1000)
    np.testing.assert_allclose(prof, profiles["x"], atol=1e-12)
    assert np.all(lo <= prof + 1e-12) and np.all(prof <= hi + 1e-12)
    assert np.max(np.abs(lo - cis["x"][0])) <= 0.05 and np.max(np.abs(hi - cis["x"][1])) <= 0.05
    assert prof[0] == pytest.approx(np.mean(x > 0.0)) and np.all(np.diff(prof) <= 0)
    per_game = metrics.performance_profile(x, taus, per_game=True)
    np.testing.assert_allclose(per_game, [np.mean(x.mean(0) > t) for t in taus])


# ---------------------------------------------------------------------------------------------- CSV


def test_csv_loads_case_insensitive_names_and_extra_columns(tmp_path):
    path = _write_csv(tmp_path / "s.csv", ["Seed,GAME,score,notes", "0,pong,10,a", "1,PONG,-20.7,b",
                                           "0,MsPacman,307.3,", "1,mspacman,6951.6,"])
    t = metrics.load_scores_csv(path)
    assert t.games == ("MsPacman", "Pong") and t.seeds["Pong"] == ("0", "1")
    np.testing.assert_allclose(t.matrix(), [[307.3, 10.0], [6951.6, -20.7]])
    s = metrics.summarize(path, reps=100)
    assert s["per_game"]["MsPacman"] == pytest.approx(0.5) and s["n_runs"] == 2 and s["n_games"] == 2


@pytest.mark.parametrize(
    "lines,where,needles",
    [
        (["game,seed", "Pong,0"], ":1:", ["missing column", "'score'", "game, seed"]),
        (["game,seed,score", "Pong,0,1", "Pacman,0,3"], ":3:", ["'game'", "Pacman", "Alien", "UpNDown"]),
        (["game,seed,score", "Pong,0,1", "Pong,1,2", "Pong,2,abc"], ":4:", ["'score'", "'abc'", "number"]),
        (["game,seed,score", "Pong,0,1", "Pong,0,2"], ":3:", ["duplicate", "Pong, 0", ":2"]),
        (["game,seed,score", "Pong,0,inf"], ":2:", ["'score'", "finite"]),
        (["game,seed,score", "Pong,,3"], ":2:", ["'seed'", "empty"]),
        (["game,seed,score", "Pong,0,3,4"], ":2:", ["expected 3 fields", "got 4"]),
    ],
)
def test_csv_errors_name_file_line_and_column(tmp_path, lines, where, needles):
    path = _write_csv(tmp_path / "bad.csv", lines)
    with pytest.raises(metrics.ScoresFileError) as e:
        metrics.load_scores_csv(path)
    msg = str(e.value)
    assert f"{path}{where}" in msg, msg
    for n in needles:
        assert n in msg, (n, msg)


def test_unequal_seeds_are_rejected_with_counts(tmp_path):
    path = _write_csv(tmp_path / "ragged.csv", ["game,seed,score", "Pong,0,1", "Pong,1,2", "Boxing,0,3"])
    with pytest.raises(metrics.ScoresFileError) as e:
        metrics.summarize(path)
    assert str(path) in str(e.value) and "Boxing: 1" in str(e.value) and "Pong: 2" in str(e.value)


def test_summarize_accepts_path_mapping_and_dataframe(tmp_path):
    import pandas as pd

    x = _random_hns(4, runs=3, games=26) * 1000
    rows = [(g, s, float(x[s, j])) for j, g in enumerate(GAMES) for s in range(3)]
    path = _write_csv(tmp_path / "s.csv", ["game,seed,score"] + [f"{g},{s},{v!r}" for g, s, v in rows])
    a = metrics.summarize(path, reps=300, seed=1)
    b = metrics.summarize({g: x[:, j] for j, g in enumerate(GAMES)}, reps=300, seed=1)
    c = metrics.summarize(pd.DataFrame(rows, columns=["game", "seed", "score"]), reps=300, seed=1)
    for k in metrics.AGGREGATES:
        assert a[k] == pytest.approx(b[k]) and c[k] == pytest.approx(b[k])
        assert a["ci"][k] == pytest.approx(b["ci"][k]) and c["ci"][k] == pytest.approx(b["ci"][k])
    assert set(a["per_game"]) == set(GAMES) and a["n_runs"] == 3
    bad = pd.DataFrame([("Pong", 0, "x")], columns=["game", "seed", "score"])
    with pytest.raises(metrics.ScoresFileError, match=r"row 0: column 'score'"):
        metrics.summarize(bad)


# ---------------------------------------------------------------------------------------------- CLI, plots


def test_main_json_last_line_and_pngs(tmp_path, capsys):
    x = _random_hns(6, runs=3) + 0.2
    raw = {g: atari_scores.RANDOM[g] + x[:, j] * (atari_scores.HUMAN[g] - atari_scores.RANDOM[g]) for j, g in enumerate(GAMES)}
    lines = ["game,seed,score"] + [f"{g},{s},{float(raw[g][s])!r}" for g in GAMES for s in range(3)]
    path = _write_csv(tmp_path / "s.csv", lines)
    out = tmp_path / "figs"
    rc = metrics_cli.main(["atari", str(path), "--json", "--compare", "--out", str(out), "--reps", "300", "--seed", "3"])
    assert rc == 0
    text = capsys.readouterr().out
    last = json.loads(text.strip().splitlines()[-1])
    for k in metrics.AGGREGATES:
        assert k in last and len(last["ci"][k]) == 2
    assert last["iqm"] == pytest.approx(float(metrics.aggregate_iqm(x)))
    assert last["superhuman"] == int(metrics.superhuman_count(x))
    assert set(last["probability_of_improvement"]) == set(atari_scores.METHODS)
    assert "DreamerV3" in text and "Krull" in text and "single-run" in text
    for name in ("performance_profile.png", "probability_of_improvement.png", "aggregates.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, name


def test_main_bad_file_exits_2_with_message(tmp_path, capsys):
    path = _write_csv(tmp_path / "bad.csv", ["game,seed,score", "Pong,0,oops"])
    assert metrics_cli.main(["atari", str(path), "--json"]) == 2
    err = capsys.readouterr().err
    assert f"{path}:2" in err and "oops" in err


def test_plots_validate_and_write(tmp_path):
    taus = np.linspace(0, 2, 5)
    p = plots.plot_performance_profiles(taus, {"a": (np.linspace(1, 0, 5), np.linspace(0.9, 0, 5), np.ones(5))},
                                        tmp_path / "p.png")
    assert p.stat().st_size > 3000
    q = plots.plot_probability_of_improvement({"a > b": (0.6, 0.5, 0.7)}, tmp_path / "q.png")
    assert q.stat().st_size > 3000
    with pytest.raises(ValueError, match="profile"):
        plots.plot_performance_profiles(taus, {"a": (np.ones(3),)}, tmp_path / "r.png")
    with pytest.raises(ValueError, match="iqm"):
        plots.plot_aggregate_intervals({"a": {"mean": (1.0,)}}, tmp_path / "s.png", metrics=("iqm",))


def test_capped_scores_are_refused_unless_allowed_and_then_flagged(tmp_path, capsys):
    from jaxprior.eval.atari_scores import GAMES, HUMAN
    from jaxprior.metrics_cli import main

    csv = tmp_path / "scores.csv"
    rows = "".join(f"{g},0,{HUMAN[g]},{'capped_2000_frames' if g == 'Pong' else 'atari100k'}\n" for g in GAMES)
    csv.write_text("game,seed,score,protocol\n" + rows)
    assert main(["atari", str(csv), "--reps", "20"]) == 2
    err = capsys.readouterr().err
    assert "1 score(s)" in err and "capped_2000_frames" in err and "--allow-capped" in err
    assert main(["atari", str(csv), "--reps", "20", "--allow-capped", "--json"]) == 0
    out = capsys.readouterr().out
    assert "WARNING" in out
    assert __import__("json").loads(out.strip().splitlines()[-1])["off_protocol"][0].endswith("capped_2000_frames")


def test_the_readme_metrics_line_runs_on_the_shipped_example(capsys, monkeypatch):
    """Issue #33.5: the README's `metrics atari` line names a scores file that exists in the repository and
    runs as written (a few seconds: one game, three runs)."""
    import pathlib
    import shlex

    from jaxprior.cli import main

    root = pathlib.Path(__file__).resolve().parent.parent
    line = next(l for l in (root / "README.md").read_text().splitlines() if "jaxprior metrics atari" in l)
    words = shlex.split(line.split("#")[0])
    assert words[0].endswith("jaxprior") and (root / words[3]).is_file(), words
    monkeypatch.chdir(root)
    assert main(words[1:] + ["--reps", "50", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["games"] == ["Boxing"] and result["n_runs"] == 3 and result["capped"] is False


def test_capped_scores_print_no_probability_of_improvement(tmp_path, capsys):
    """Issue #33.5: with --allow-capped every aggregate and every capped game's row is marked, and no
    P(ours > method) is printed (it read as a result: P(ours > SPR) = 1.000 from capped episodes)."""
    from jaxprior.metrics_cli import CAPPED, main

    csv = tmp_path / "eval.csv"
    csv.write_text("game,seed,score,protocol\nPong,0,21.0,capped_800_frames\nBoxing,0,50.0,atari100k\n")
    out_dir = tmp_path / "plots"
    assert main(["atari", str(csv), "--reps", "20", "--allow-capped", "--compare", "--out", str(out_dir), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert not any(l.strip().startswith("P(ours >") for l in lines), lines
    assert any("probability of improvement" in l and "not computed" in l for l in lines)
    pong = next(l for l in lines if l.startswith("Pong"))
    boxing = next(l for l in lines if l.startswith("Boxing"))
    assert pong.endswith(CAPPED) and not boxing.endswith(CAPPED)
    for key in ("mean ", "median ", "iqm ", "optimality_gap ", "#superhuman "):
        assert next(l for l in lines if l.startswith(key)).endswith(CAPPED), key
    result = json.loads(lines[-1])
    assert result["capped"] is True and result["probability_of_improvement"] is None
    assert not (out_dir / "probability_of_improvement.png").exists()
    assert (out_dir / "aggregates.png").exists()
