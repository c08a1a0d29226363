"""Chapter-2 runner pieces: Table 2.6 writer, expert ranges, Fig. 2.12, presets (the full run is `make train-reward`)."""

import numpy as np
import pytest

import experiments
from jaxprior.reward.dataset import write_synthetic_dataset
from jaxprior.reward.experiment import RewardExperimentConfig, expert_ranges, plot_fig_2_12, write_table


def test_table_2_6_and_expert_ranges(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", n_expert=3, n_novice=2, steps=(60, 80), seed=0)
    ranges = expert_ranges(ds, ds.expert_ids)
    torque_end = [float(ds[i]["engine_torque_avg_pct"][-1]) for i in ds.expert_ids]
    assert ranges["Avg. Torque (in %)"] == (min(torque_end), max(torque_end))
    finals = {s: [{"engine_torque_avg_pct": 40.0 + k, "engine_avg_power_pct": 20.0, "fuel_rate_avg_pct": 5.0,
                   "total_infractions": float(k)} for k in (0, 2)] for s in ("task", "safety")}
    write_table(tmp_path / "t.csv", tmp_path / "t.md", finals, ranges, ("task", "safety"))
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert rows[0].startswith("quantity,expert_range_ours,task_mean,task_std")
    torque = rows[1].split(",")
    assert float(torque[2]) == 41.0 and float(torque[3]) == 1.0  # mean and s.d. over the two seeds
    md = (tmp_path / "t.md").read_text()
    assert "51.73" in md and "Total Infractions" in md  # the thesis values sit beside ours


def test_fig_2_12_plot(tmp_path):
    run = {"env_steps": [1, 2, 3], "prior/goal_distance": [3.0, 2.0, 1.0], "prior/dynamic_reward": [0.1, 0.2, 0.3],
           "prior/safety_reward": [0.5, 0.6, 0.7]}
    plot_fig_2_12({"task": [run, run], "dynamic": [run]}, tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 1000


def test_presets_and_bad_setting():
    for name in ("cpu", "paper"):
        cfg = experiments.get("reward", name)
        assert set(cfg.settings) == {"task", "dynamic", "safety", "dynamic_safety"}
    assert experiments.get("reward", "paper").prior_epochs == 1000
    with pytest.raises(ValueError, match="dynamic_safety"):
        RewardExperimentConfig(settings=("task", "both"))


def test_each_ppo_sub_run_has_a_progress_bar_of_its_setting_and_seed(tmp_path, monkeypatch):
    """run() up to its PPO sub-runs with everything heavy replaced (no simulation, no compilation): the bar labels
    it hands to run_ppo."""
    import flax.struct

    from jaxprior.core import driver, reporting
    from jaxprior.envs.excavator import env as excavator_env
    from jaxprior.reward import experiment, kl_reward

    @flax.struct.dataclass
    class State:
        hook_states: tuple = ()

    class FakePPO:
        init = staticmethod(lambda key: State())

    class FakeHook:
        def __init__(self, prior, setting):
            pass

        def state_for(self, setting):
            return ()

    class Enough(Exception):
        pass

    labels = []

    def fake_run_ppo(ppo, *, desc, **kwargs):
        labels.append(desc)
        if len(labels) == 2:
            raise Enough
        return {"state": None}

    write_synthetic_dataset(tmp_path / "dataset", n_expert=3, n_novice=1, steps=(60, 60), seed=0)
    (tmp_path / "prior.npz").write_bytes(b"")
    (tmp_path / "prior.json").write_text("{}")
    monkeypatch.setattr(kl_reward, "load_prior", lambda path: None)
    monkeypatch.setattr(excavator_env, "ExcavatorEnv", lambda *a: None)
    monkeypatch.setattr(experiment, "RewardPriorHook", FakeHook)
    monkeypatch.setattr(experiment, "make_train", lambda *a, **k: FakePPO())
    monkeypatch.setattr(driver, "run_ppo", fake_run_ppo)
    monkeypatch.setattr(experiment.Evaluator, "evaluate", lambda self, *a: {})
    monkeypatch.setattr(reporting, "read_metrics", lambda path: [])
    cfg = RewardExperimentConfig(n_train_experts=1, settings=("task", "dynamic_safety"), seeds=(3,))
    with pytest.raises(Enough):
        experiment.run(cfg, tmp_path, resume=True, show_progress=False)
    assert labels == ["reward task seed 3", "reward dynamic_safety seed 3"]
