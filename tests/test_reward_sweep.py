"""`jaxprior reward sweep`'s cell planning and resume bookkeeping (jaxprior.reward.sweep) with a stand-in
runner that writes what experiment.run writes first (config.json) and last (summary.json): the order, the
skip of done cells, the resume of a started one, the dataset copy and the spec checks. It does not train:
the real pipeline's resume is tests of reward train's own (cost: < 2 s, no JAX compile)."""

import json

import pytest

from experiments.reward import PRESETS
from jaxprior.reward import sweep


def _spec(tmp_path, cells, common=("seeds=0",)):
    path = tmp_path / "spec.json"
    path.write_text(json.dumps({"preset": "cpu", "common": list(common), "cells": cells}))
    return sweep.load_spec(path)


class Runner:
    """Writes config.json, a dataset stand-in and summary.json (with finals); stops on ``stop_in``."""

    def __init__(self, stop_in=None):
        self.calls, self.stop_in = [], stop_in

    def __call__(self, cfg, cell_dir, *, resume, show_progress):
        self.calls.append((cell_dir.name, resume, (cell_dir / "dataset" / "index.csv").exists()))
        cell_dir.mkdir(parents=True, exist_ok=True)
        (cell_dir / "config.json").write_text("{}")
        (cell_dir / "dataset").mkdir(exist_ok=True)
        (cell_dir / "dataset" / "index.csv").write_text("id\n")
        if cell_dir.name == self.stop_in:
            raise KeyboardInterrupt
        finals = {s: [{"engine_torque_avg_pct": 30.0, "engine_avg_power_pct": 15.0, "fuel_rate_avg_lph": 4.0,
                       "total_infractions": 2.0 + i, "final_goal_distance": 1.0 + i, "success_rate": 0.5}
                      for i, _ in enumerate(cfg.seeds)] for s in cfg.settings}
        (cell_dir / "summary.json").write_text(json.dumps({"config": {"seeds": list(cfg.seeds)}, "finals": finals}))


def test_plan_lists_cells_in_order_with_their_configs(tmp_path):
    spec = _spec(tmp_path, {"a": [], "b": ["ppo.total_env_steps=4096", "settings=task,safety"],
                            "c": {"preset": "medium", "set": []}})
    cells = sweep.plan(spec, tmp_path / "R", PRESETS)
    assert [c["name"] for c in cells] == ["a", "b", "c"] and {c["state"] for c in cells} == {"pending"}
    assert cells[1]["config"].ppo.total_env_steps == 4096 and cells[1]["sub_runs"] == 2
    assert cells[1]["agent_steps"] == 2 * 4096 and cells[2]["config"].operators == 200  # medium's
    assert "3/3" not in sweep.format_plan(cells) and "0/3 cells done" in sweep.format_plan(cells)


def test_resume_skips_done_cells_and_resumes_the_started_one(tmp_path):
    spec = _spec(tmp_path, {"a": [], "b": ["ppo.total_env_steps=4096"], "c": ["dataset_seed=7"]})
    first = Runner(stop_in="b")
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, tmp_path / "R", PRESETS, show_progress=False, runner=first)
    assert first.calls == [("a", False, False), ("b", False, True)]  # b got a's dataset (same population)
    states = {c["name"]: c["state"] for c in sweep.plan(spec, tmp_path / "R", PRESETS)}
    assert states == {"a": "done", "b": "started", "c": "pending"}
    second = Runner()
    result = sweep.run_sweep(spec, tmp_path / "R", PRESETS, show_progress=False, runner=second)
    assert second.calls == [("b", True, True), ("c", False, False)]  # c: another dataset_seed, nothing copied
    assert {c["state"] for c in result["cells"]} == {"done"}
    report = json.loads((tmp_path / "R" / "frontier.json").read_text())
    assert report["n_policies"]["task"] == 1  # the three cells' one-seed Task policies are identical: kept once


def test_a_recorded_cell_may_not_change_but_cells_may_be_added(tmp_path):
    sweep.run_sweep(_spec(tmp_path, {"a": []}), tmp_path / "R", PRESETS, show_progress=False, runner=Runner())
    with pytest.raises(sweep.SweepError, match="cell a was recorded"):
        sweep.merge_recorded(tmp_path / "R", _spec(tmp_path, {"a": ["dataset_seed=3"]}))
    with pytest.raises(sweep.SweepError, match="common"):
        sweep.merge_recorded(tmp_path / "R", _spec(tmp_path, {"a": []}, common=()))
    runner = Runner()
    sweep.run_sweep(_spec(tmp_path, {"a": [], "z": ["dataset_seed=2"]}), tmp_path / "R", PRESETS,
                    show_progress=False, runner=runner)
    assert [c[0] for c in runner.calls] == ["z"]
    assert set(json.loads((tmp_path / "R" / "sweep.json").read_text())["cells"]) == {"a", "z"}


@pytest.mark.parametrize("spec, match", [
    ({"cells": {"a": []}}, "preset"),
    ({"preset": "cpu", "cells": {}}, "empty"),
    ({"preset": "cpu", "cells": {"a": ["nokey"]}}, "key=value"),
    ({"preset": "cpu", "cells": {"../x": []}}, "directory name"),
])
def test_bad_specs_are_named(spec, match):
    with pytest.raises(sweep.SweepError, match=match):
        sweep.check_spec(spec)


def test_cli_list_and_bad_input(tmp_path, capsys):
    from jaxprior.reward.cli import main

    path = tmp_path / "spec.json"
    path.write_text(json.dumps({"preset": "cpu", "cells": {"a": ["seeds=0,1"]}}))
    assert main(["sweep", str(path), "--run-dir", str(tmp_path / "R"), "--list"], PRESETS) == 0
    assert "pending" in capsys.readouterr().out and not (tmp_path / "R").exists()
    path.write_text(json.dumps({"preset": "cpu", "cells": {"a": ["ppo.no_such_key=1"]}}))
    assert main(["sweep", str(path), "--run-dir", str(tmp_path / "R"), "--list"], PRESETS) == 2
    assert main(["sweep", str(tmp_path / "none.json"), "--run-dir", str(tmp_path / "R")], PRESETS) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 2  # one line each


def test_numeric_prior_weight_and_the_resume_of_a_run_recorded_without_it(tmp_path):
    """The weight sweep's key (experiment.prior_weight_value) and a run dir whose config.json predates it."""
    import dataclasses
    from types import SimpleNamespace

    from jaxprior.core.config import to_dict
    from jaxprior.reward import experiment

    env = SimpleNamespace(start_goal_distance=10.0)
    cfg = PRESETS["cpu"]()
    assert experiment.prior_weight(cfg, env) == 1.0
    assert experiment.prior_weight(dataclasses.replace(cfg, prior_weights="start_distance"), env) == pytest.approx(0.1)
    assert experiment.prior_weight(dataclasses.replace(cfg, prior_weight_value=0.03), env) == pytest.approx(0.03)
    old = {k: v for k, v in to_dict(cfg).items() if k != "prior_weight_value"}
    (tmp_path / "config.json").write_text(json.dumps(old))
    experiment.open_experiment(tmp_path, cfg, resume=True)  # the absent key reads as 0 (from prior_weights)
    with pytest.raises(Exception, match="prior_weight_value"):
        experiment.open_experiment(tmp_path, dataclasses.replace(cfg, prior_weight_value=0.3), resume=True)
