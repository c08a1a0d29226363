"""The scripts that made committed results (scripts/<chapter>/): every one answers --help, and those whose inputs are
committed reproduce the committed outputs; the Table 2.6 merge tool runs on two small run directories.

Cheap (no training, no simulation): the scripts run in this process on committed JSON or a synthetic dataset.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import pathlib
import shutil

import numpy as np
import pytest

from synthetic_operators import write_synthetic_dataset

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
SCRIPTS = sorted(".".join(p.relative_to(ROOT).with_suffix("").parts) for p in (ROOT / "scripts").glob("ch*/*.py")
                 if p.name != "__init__.py")


def run(module: str, argv: list[str]) -> tuple[int, str, str]:
    """``module.main(argv)`` in this process: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = importlib.import_module(module).main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def same(a, b, rel=1e-12) -> bool:
    """Equal JSON trees, floats to ``rel`` (a bootstrap quantile may differ in its last bit across numpy builds)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k], rel) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(same(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=rel, abs=1e-15)
    return a == b


def test_no_script_left_in_results():
    assert not list(RESULTS.glob("*.py")), "scripts live in scripts/<chapter>/, results in docs/results/"


@pytest.mark.parametrize("module", SCRIPTS)
def test_help(module):
    code, out, _ = run(module, ["--help"])
    assert code == 0 and out.startswith(f"usage: python -m {module}"), out[:200]


def test_bad_input_is_one_line_and_status_2(tmp_path):
    code, out, err = run("scripts.ch2.compare_presets_table_2_6",
                         [str(tmp_path / "missing.json"), str(tmp_path / "b.json"), str(tmp_path / "out.json")])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "missing.json" in err, err
    code, _, err = run("scripts.ch2.compare_presets_table_2_6", ["only-one-argument"])
    assert code == 2 and len(err.strip().splitlines()) == 1, err


def test_compare_presets_reproduces_the_committed_comparison(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the committed file records its inputs' paths relative to the repository
    out = tmp_path / "vs_medium.json"
    code, _, err = run("scripts.ch2.compare_presets_table_2_6", ["docs/results/ch2_medium_12hz_20261218_direction.json",
                       "docs/results/ch2_paper_literal_20261218_direction.json", str(out)])
    assert code == 0, err
    assert json.loads(out.read_text()) == json.loads((RESULTS / "ch2_paper_literal_20261218_vs_medium.json").read_text())


def _runs_from_committed_summaries(tmp_path, stem: str) -> list[str]:
    """Run directories holding the committed summaries of a two-process variant (seeds 0-2 and 3-4)."""
    dirs = []
    for part, name in (("012", "A"), ("34", "B")):
        d = tmp_path / f"{stem}_{name}"
        d.mkdir()
        shutil.copy(RESULTS / f"ch2_single_deviation_20261218b_{stem}_summary_seeds{part}.json", d / "summary.json")
        dirs.append(str(d))
    return dirs


def test_single_deviation_scripts_reproduce_the_committed_dynamic_tables(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    dirs = _runs_from_committed_summaries(tmp_path, "dr")
    out = tmp_path / "dynamic.json"
    code, _, err = run("scripts.ch2.single_deviation_vs_medium",
                       ["docs/results/ch2_medium_12hz_20261218_direction.json", "dynamic", str(out),
                        "dynamics.decoder_input_dropout=0=" + ",".join(dirs)])
    assert code == 0, err
    got, want = json.loads(out.read_text()), json.loads((RESULTS / "ch2_single_deviation_20261218b_dynamic.json").read_text())
    for variant in want["variants"].values():
        variant.pop("run_dirs")
    for variant in got["variants"].values():
        variant.pop("run_dirs")
    assert got == want
    out = tmp_path / "dynamic_iqr.json"
    code, _, err = run("scripts.ch2.single_deviation_vs_iqr", ["docs/results/ch2_medium_12hz_20261218_iqr_direction.json",
                                                               "dynamic", str(out), ",".join(dirs)])
    assert code == 0, err
    got, want = (json.loads(out.read_text()),
                 json.loads((RESULTS / "ch2_single_deviation_20261218b_dynamic_iqr.json").read_text()))
    got.pop("run_dirs"), want.pop("run_dirs")
    assert got == want


def test_tradeoff_reproduces_the_committed_spearman(tmp_path):
    prefix = str(tmp_path / "tradeoff")
    code, _, err = run("scripts.ch2.safety_distance_infraction_tradeoff", [prefix])
    assert code == 0, err
    assert same(json.loads((tmp_path / "tradeoff.json").read_text()),
                json.loads((RESULTS / "ch2_single_deviation_20261218b_tradeoff.json").read_text()))
    assert (tmp_path / "tradeoff.png").read_bytes() == (RESULTS / "ch2_single_deviation_20261218b_tradeoff.png").read_bytes()


def test_absorbing_plot_draws_the_committed_curves_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "probe.png"
    assert run("scripts.ch2.plot_absorbing_probes", [str(out)])[0] == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    code, _, err = run("scripts.ch2.plot_absorbing_probes", [str(out)])
    assert code == 2 and "--force" in err


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("ds"), n_expert=3, n_novice=3, steps=(60, 90), seed=0)


def test_infractions_by_goal_distance_counts_every_increment(dataset, tmp_path):
    from jaxprior.envs.excavator.events import COUNTERS

    out = tmp_path / "by_distance.json"
    assert run("scripts.ch2.infractions_by_goal_distance", [str(dataset.directory), str(out)])[0] == 0
    got = json.loads(out.read_text())
    total = sum(int(np.sum(dataset[i][c])) for i in dataset.ids for c in COUNTERS)
    frames = sum(dataset[i].steps for i in dataset.ids)
    assert sum(got["all"]["infractions"]) == total and sum(got["all"]["frames"]) == frames


def test_single_feature_baselines_score_the_listed_sessions(dataset, tmp_path):
    from jaxprior.reward.stats import roc_auc

    sep = {"sessions": {i: {"expert": bool(dataset.index[i].expert), "table_2_2_score": float(dataset.index[i].score)}
                        for i in dataset.ids}}
    (tmp_path / "separation.json").write_text(json.dumps(sep))
    out = tmp_path / "baselines.json"
    assert run("scripts.ch2.single_feature_baselines", [str(dataset.directory), str(tmp_path / "separation.json"),
                                                        str(out)])[0] == 0
    got = json.loads(out.read_text())["session length (steps)"]
    labels = np.array([sep["sessions"][i]["expert"] for i in dataset.ids])
    assert got["roc_auc"] == roc_auc(-np.array([dataset[i].steps for i in dataset.ids], float), labels)


def _reward_run(root: pathlib.Path, dataset, settings, seeds, finals_of) -> pathlib.Path:
    """A directory laid out as `reward train` leaves it (dataset/, prior.npz, summary.json, per-seed metrics)."""
    root.mkdir()
    shutil.copytree(dataset.directory, root / "dataset")
    (root / "prior.npz").write_bytes(b"the same prior")
    (root / "summary.json").write_text(json.dumps({"config": {"settings": list(settings), "seeds": list(seeds)},
                                                   "finals": {s: [finals_of(s, k) for k in seeds] for s in settings}}))
    for s in settings:
        for k in seeds:
            d = root / "ppo" / s / f"seed{k}"
            d.mkdir(parents=True)
            rows = [{"step": t, "env_steps": 64 * t, "prior/goal_distance": 5.0 - t, "prior/dynamic_reward": 0.1 * t,
                     "prior/safety_reward": 0.2 * t} for t in range(1, 4)]
            (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return root


def test_merge_table_2_6_joins_two_runs_as_one(dataset, tmp_path):
    from jaxprior.reward import experiment

    rng = np.random.default_rng(0)
    keys = ["total_infractions", "success_rate", "final_goal_distance", *experiment.TABLE_ROWS.values()]

    def final(setting, seed):
        return {k: float(rng.uniform(0, 10)) for k in keys}

    a = _reward_run(tmp_path / "a", dataset, ("task", "dynamic"), (0, 1, 2), final)
    b = _reward_run(tmp_path / "b", dataset, ("safety", "dynamic_safety"), (0, 1, 2), final)
    out = tmp_path / "merged"
    code, stdout, err = run("scripts.ch2.merge_table_2_6", ["--runs", str(a), str(b), "--out", str(out)])
    assert code == 0, err
    for name in ("table_2_6.csv", "table_2_6_ci.csv", "table_2_6.md", "direction.json", "fig_2_12.png"):
        assert (out / name).exists(), name
    merged = json.loads((out / "direction.json").read_text())
    finals = {s: json.loads((r / "summary.json").read_text())["finals"][s] for r, ss in ((a, ("task", "dynamic")),
              (b, ("safety", "dynamic_safety"))) for s in ss}
    assert merged["finals"] == finals
    ranges = experiment.expert_ranges(dataset, dataset.expert_ids)
    assert merged["direction_checks"][: len(experiment.direction_checks(finals, ranges))] == json.loads(
        json.dumps(experiment.direction_checks(finals, ranges), default=float))
    assert "Total Infractions" in stdout
    # outputs are kept without --force; the same seed of a setting in two runs, or two priors, are refused
    assert run("scripts.ch2.merge_table_2_6", ["--runs", str(a), str(b), "--out", str(out)])[0] == 2
    code, _, err = run("scripts.ch2.merge_table_2_6", ["--runs", str(a), f"{a}:task", "--out", str(tmp_path / "o2")])
    assert code == 2 and "more than one run" in err and len(err.strip().splitlines()) == 1
    (b / "prior.npz").write_bytes(b"another prior")
    code, _, err = run("scripts.ch2.merge_table_2_6", ["--runs", str(a), str(b), "--out", str(tmp_path / "o3")])
    assert code == 2 and "prior.npz differs" in err
