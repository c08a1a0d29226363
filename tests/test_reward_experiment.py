"""Chapter-2 runner pieces: Table 2.6 writer, expert ranges, Fig. 2.12, presets (the full run is `make train-reward`)."""

import numpy as np
import pytest

import experiments
from synthetic_operators import write_synthetic_dataset
from jaxprior.reward.experiment import (RewardExperimentConfig, _roc_curve, direction_checks, expert_ranges, plot_fig_2_12,
                                        plot_separation, write_table)
from jaxprior.reward.stats import t_interval, welch_interval


def test_table_2_6_and_expert_ranges(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", n_expert=3, n_novice=2, steps=(60, 80), seed=0)
    ranges = expert_ranges(ds, ds.expert_ids)
    torque_end = [float(ds[i]["engine_torque_avg_pct"][-1]) for i in ds.expert_ids]
    assert ranges["Avg. Torque (in %)"] == (min(torque_end), max(torque_end))
    iqr = expert_ranges(ds, ds.expert_ids, (0.25, 0.75))
    assert iqr["Avg. Torque (in %)"] == pytest.approx(tuple(np.quantile(torque_end, [0.25, 0.75])))
    with pytest.raises(ValueError, match="0 <= lo <= hi <= 1"):
        expert_ranges(ds, ds.expert_ids, (0.75, 0.25))
    finals = {s: [{"engine_torque_avg_pct": 40.0 + k, "engine_avg_power_pct": 20.0, "fuel_rate_avg_lph": 5.0,
                   "total_infractions": float(k)} for k in (0, 2)] for s in ("task", "safety")}
    write_table(tmp_path / "t.csv", tmp_path / "t.md", finals, ranges, ("task", "safety"), iqr)
    rows = (tmp_path / "t.csv").read_text().splitlines()
    assert rows[0].startswith("quantity,expert_range_ours,task_mean,task_std")
    torque = rows[1].split(",")
    assert float(torque[2]) == 41.0 and float(torque[3]) == 1.0  # mean and s.d. over the two seeds
    md = (tmp_path / "t.md").read_text()
    assert "51.73" in md and "Total Infractions" in md  # the thesis values sit beside ours
    lo, hi = iqr["Avg. Torque (in %)"]
    assert "Expert IQR (ours)" in md and f"| {lo:.1f}-{hi:.1f} | 41.00" in md
    assert all(line.count("|") == md.splitlines()[2].count("|") for line in md.splitlines()[2:] if line)
    ci = (tmp_path / "t_ci.csv").read_text().splitlines()
    assert ci[0].startswith("quantity,task_mean,task_ci_lo,task_ci_hi")
    mean, lo, hi = map(float, ci[1].split(",")[1:4])
    assert mean == 41.0 and lo == pytest.approx(41.0 - 12.706, abs=1e-3) and hi == pytest.approx(41.0 + 12.706, abs=1e-3)


def test_t_interval():
    m, lo, hi = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    assert m == 3.0 and hi - m == pytest.approx(2.776 * np.std([1, 2, 3, 4, 5], ddof=1) / np.sqrt(5), rel=1e-3)
    assert t_interval([2.0]) == (2.0, 2.0, 2.0)


def test_welch_interval_matches_scipys_unequal_variance_t_test():
    from scipy import stats

    a, b = [3.1, 0.4, 7.3, 6.0, 4.1], [8.2, 12.5, 6.6, 9.9]
    diff, lo, hi = welch_interval(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert diff == pytest.approx(np.mean(a) - np.mean(b)) and (lo, hi) == pytest.approx((ref.low, ref.high))
    assert welch_interval([2.0], b)[1:] == (np.mean([2.0]) - np.mean(b),) * 2  # one seed: no interval
    assert welch_interval([1.0, 1.0], [3.0, 3.0]) == (-2.0, -2.0, -2.0)  # no spread


def test_direction_checks_read_the_sign_and_the_interval():
    ranges = {"Avg. Torque (in %)": (24.0, 34.0), "Avg. Power (in %)": (10.0, 20.0),
              "Avg. Fuel Consumption (in %)": (3.0, 5.0), "Total Infractions": (0.0, 0.0)}

    def final(torque, infractions):
        return {"engine_torque_avg_pct": torque, "engine_avg_power_pct": 15.0, "fuel_rate_avg_lph": 4.0,
                "total_infractions": infractions}

    finals = {"task": [final(50.0 + k, 30.0 + k) for k in range(5)],
              "safety": [final(50.0 + k, 0.0 + k % 2) for k in range(5)],  # far fewer infractions
              "dynamic": [final(40.0 - k, 30.0) for k in range(5)],  # torque nearer the expert range
              "dynamic_safety": [final(52.0 + 3 * (-1) ** k, 31.0 + 8 * (-1) ** k) for k in range(5)]}
    checks = {(c["quantity"], c["setting"]): c for c in direction_checks(finals, ranges)}
    assert checks[("Total Infractions", "safety")]["holds"] is True
    assert checks[("Total Infractions", "safety")]["setting_minus_task"] == pytest.approx(0.4 - 32.0)
    assert checks[("Avg. Torque (in %)", "dynamic")]["holds"] is True
    assert checks[("Avg. Torque (in %)", "dynamic_safety")]["holds"] is None  # interval straddles 0
    assert checks[("Avg. Power (in %)", "dynamic")]["setting_minus_task"] == 0.0  # both inside the range
    narrow = {k: (v[0] + 2.0, v[1] - 2.0) for k, v in ranges.items()}
    by_iqr = direction_checks(finals, narrow, "expert IQR", infractions=False)
    assert {c["quantity"] for c in by_iqr} == {"Avg. Torque (in %)", "Avg. Power (in %)", "Avg. Fuel Consumption (in %)"}
    assert all(c["measure"] == "distance to the expert IQR" for c in by_iqr)
    finals["safety"] = [final(50.0, 60.0 + k) for k in range(5)]
    checks = {(c["quantity"], c["setting"]): c for c in direction_checks(finals, ranges)}
    assert checks[("Total Infractions", "safety")]["holds"] is False


def test_roc_curve_and_separation_plots(tmp_path):
    fpr, tpr = _roc_curve(np.array([0.9, 0.8, 0.8, 0.1]), np.array([True, False, True, False]))
    assert fpr.tolist() == [0.0, 0.0, 0.5, 1.0] and tpr.tolist() == [0.0, 0.5, 1.0, 1.0]  # the tie steps together
    sessions = {f"s{i}": {"expert": i < 3, "table_2_2_score": -10.0 * i,
                          "learned": {"combined": -i, "dynamic": -2 * i, "safety": -float(i % 4)}} for i in range(8)}
    sep = {"n_expert": 3, "n_novice": 5, "aggregate": "total", "spearman": 1.0, "roc_auc": 1.0, "roc_auc_dynamic": 1.0,
           "roc_auc_safety": 0.7, "roc_auc_ci": [0.9, 1.0]}
    plot_separation(sessions, sep, tmp_path / "roc.png", tmp_path / "scatter.png")
    assert (tmp_path / "roc.png").stat().st_size > 1000 and (tmp_path / "scatter.png").stat().st_size > 1000


def test_fig_2_12_plot(tmp_path):
    run = {"env_steps": [1, 2, 3], "prior/goal_distance": [3.0, 2.0, 1.0], "prior/dynamic_reward": [0.1, 0.2, 0.3],
           "prior/safety_reward": [0.5, 0.6, 0.7]}
    plot_fig_2_12({"task": [run, run], "dynamic": [run]}, tmp_path / "f.png")
    assert (tmp_path / "f.png").stat().st_size > 1000


def test_presets_and_bad_setting():
    for name in ("cpu", "medium", "paper-literal", "paper"):
        cfg = experiments.get("reward", name)
        assert set(cfg.settings) == {"task", "dynamic", "safety", "dynamic_safety"}
    assert experiments.get("reward", "paper").prior_epochs == 1000
    literal = experiments.get("reward", "paper-literal")  # Eq. 2.1-2.9 as printed, §2.2.5's budget
    assert (literal.dynamics.decoder_input_dropout, literal.dynamics.level_skip) == (0.0, False)
    assert (literal.infraction.beta, literal.infraction.grid_max, literal.reward.form) == (1.0, 0, "literal")
    assert (literal.ppo.learning_rate, literal.ppo.value_learning_rate, literal.ppo.total_env_steps) == (3e-4, 1e-3, 140_000)
    medium = experiments.get("reward", "medium")
    assert medium.operators >= 200 and len(medium.seeds) >= 5  # issue #12: >= 200 operators, >= 5 seeds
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
        def __init__(self, prior, setting, **weights):
            hooks.append(weights)

        def state_for(self, setting):
            return ()

    class Enough(Exception):
        pass

    labels, hooks = [], []

    def fake_run_ppo(ppo, *, desc, **kwargs):
        labels.append(desc)
        if len(labels) == 2:
            raise Enough
        return {"state": None, "train_wall_s": 0.0}

    write_synthetic_dataset(tmp_path / "dataset", n_expert=3, n_novice=1, steps=(60, 60), seed=0)
    (tmp_path / "prior.npz").write_bytes(b"")
    (tmp_path / "prior.json").write_text("{}")
    monkeypatch.setattr(kl_reward, "load_prior", lambda path: None)
    monkeypatch.setattr(kl_reward, "prior_calibration", lambda path: None)  # the empty fake prior records none
    monkeypatch.setattr(kl_reward, "prior_frames_per_step", lambda path: 1)  # nor a rate
    monkeypatch.setattr(excavator_env, "ExcavatorEnv", lambda *a, **k: type("Env", (), {"start_goal_distance": 8.0})())
    monkeypatch.setattr(experiment, "RewardPriorHook", FakeHook)
    monkeypatch.setattr(experiment, "make_train", lambda *a, **k: FakePPO())
    monkeypatch.setattr(driver, "run_ppo", fake_run_ppo)
    monkeypatch.setattr(experiment.Evaluator, "evaluate", lambda self, *a: {})
    monkeypatch.setattr(reporting, "read_metrics", lambda path: [])
    cfg = RewardExperimentConfig(n_train_experts=1, settings=("task", "dynamic_safety"), seeds=(3,), goal_bonus=100.0,
                                 goal_bonus_priors=True, prior_weights="start_distance")
    with pytest.raises(Enough):
        experiment.run(cfg, tmp_path, resume=True, show_progress=False)
    assert labels == ["reward task seed 3", "reward dynamic_safety seed 3"]
    # the weights 1/||G - B_0|| of the env's start-goal distance, and the absorbing value of the goal bonus
    assert hooks == [{"dynamic_weight": 0.125, "safety_weight": 0.125, "goal_value": 100.0}]


def test_goal_bonus_reaches_the_ppo_env_only_when_set():
    from jaxprior.envs.excavator.env import ExcavatorConfig
    from jaxprior.reward.experiment import ppo_env_config

    assert ppo_env_config(RewardExperimentConfig()) is None  # the thesis' env, as before
    own = ExcavatorConfig(reset_noise=0.01)
    assert ppo_env_config(RewardExperimentConfig(), own) is own
    assert ppo_env_config(RewardExperimentConfig(goal_bonus=100.0)) == ExcavatorConfig(goal_bonus=100.0)
    assert ppo_env_config(RewardExperimentConfig(goal_bonus=100.0), own) == ExcavatorConfig(reset_noise=0.01, goal_bonus=100.0)
    fast = RewardExperimentConfig(goal_bonus=100.0, frames_per_step=5)  # the thesis code's 12 Hz agent
    assert ppo_env_config(fast) == ExcavatorConfig(goal_bonus=100.0, frames_per_step=5)
    assert ppo_env_config(RewardExperimentConfig(frames_per_step=5), own) == ExcavatorConfig(reset_noise=0.01, frames_per_step=5)
    with pytest.raises(ValueError, match="goal_bonus_priors=true .* needs goal_bonus > 0"):
        RewardExperimentConfig(goal_bonus_priors=True)
