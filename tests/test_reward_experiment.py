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


class _Saved:
    """Records every matplotlib figure saved while it is active (the plot functions draw and save for real)."""

    def __init__(self, monkeypatch):
        from matplotlib.figure import Figure

        self.figures, save = [], Figure.savefig

        def record(fig, *args, **kwargs):
            self.figures.append(fig)
            return save(fig, *args, **kwargs)

        monkeypatch.setattr(Figure, "savefig", record)


def test_roc_curve_and_separation_plots(tmp_path, monkeypatch):
    fpr, tpr = _roc_curve(np.array([0.9, 0.8, 0.8, 0.1]), np.array([True, False, True, False]))
    assert fpr.tolist() == [0.0, 0.0, 0.5, 1.0] and tpr.tolist() == [0.0, 0.5, 1.0, 1.0]  # the tie steps together
    sessions = {f"s{i}": {"expert": i < 3, "table_2_2_score": -10.0 * i,
                          "learned": {"combined": -i, "dynamic": -2 * i, "safety": -float(i % 4)}} for i in range(8)}
    sep = {"n_expert": 3, "n_novice": 5, "aggregate": "total", "spearman": 1.0, "roc_auc": 1.0, "roc_auc_dynamic": 1.0,
           "roc_auc_safety": 0.7, "roc_auc_ci": [0.9, 1.0]}
    saved = _Saved(monkeypatch)
    plot_separation(sessions, sep, tmp_path / "roc.png", tmp_path / "scatter.png")
    roc, scatter = saved.figures
    # the ROC panel draws each learned score's curve, as _roc_curve computes it, under its AUC
    labels = np.array([sessions[i]["expert"] for i in sessions])
    lines = {ln.get_label(): ln for ln in roc.axes[0].get_lines()}
    for kind, auc in (("combined", "AUC 1.00 [0.90, 1.00]"), ("dynamic", "AUC 1.00"), ("safety", "AUC 0.70")):
        (label,) = [k for k in lines if k.startswith(f"{kind}: ")]
        assert label == f"{kind}: {auc}"
        x, y = _roc_curve(np.array([sessions[i]["learned"][kind] for i in sessions]), labels)
        np.testing.assert_array_equal(lines[label].get_xdata(), x)
        np.testing.assert_array_equal(lines[label].get_ydata(), y)
    # the scatter: every novice and every expert at (Table 2.2 score, combined learned score)
    points = {c.get_label(): c.get_offsets() for c in scatter.axes[0].collections}
    np.testing.assert_array_equal(points["expert"], [[-10.0 * i, -i] for i in range(3)])
    np.testing.assert_array_equal(points["novice"], [[-10.0 * i, -i] for i in range(3, 8)])
    assert (tmp_path / "roc.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fig_2_12_plot(tmp_path, monkeypatch):
    runs = [{"env_steps": [1, 2, 3], "prior/goal_distance": [3.0, 2.0, 1.0], "prior/dynamic_reward": [0.1, 0.2, 0.3],
             "prior/safety_reward": [0.5, 0.6, 0.7]},
            {"env_steps": [1, 2, 3], "prior/goal_distance": [5.0, 2.0, 0.0], "prior/dynamic_reward": [0.3, 0.2, 0.1],
             "prior/safety_reward": [0.9, 0.6, 0.5]}]
    saved = _Saved(monkeypatch)
    plot_fig_2_12({"task": runs, "dynamic": runs[:1]}, tmp_path / "f.png")
    (fig,) = saved.figures
    keys = ("prior/goal_distance", "prior/dynamic_reward", "prior/safety_reward")
    for ax, key in zip(fig.axes, keys):  # one panel per quantity: the mean over seeds of each setting, and its range
        (task, dynamic) = ax.get_lines()
        assert (task.get_label(), dynamic.get_label()) == ("task (mean)", "dynamic")  # one seed: no mean, no band
        ys = np.array([r[key] for r in runs])
        np.testing.assert_allclose(task.get_ydata(), ys.mean(0))
        np.testing.assert_allclose(dynamic.get_ydata(), ys[0])
        band = ax.collections[0].get_paths()[0].vertices[:, 1]
        assert band.min() == pytest.approx(ys.min()) and band.max() == pytest.approx(ys.max())
    assert len(fig.axes) == 3


def test_presets_and_bad_setting():
    # the four settings of Table 2.6 in every preset; a setting outside them is refused
    for name in ("cpu", "medium", "paper-literal", "paper"):
        cfg = experiments.get("reward", name)
        assert set(cfg.settings) == {"task", "dynamic", "safety", "dynamic_safety"}
    with pytest.raises(ValueError, match="dynamic_safety"):
        RewardExperimentConfig(settings=("task", "both"))


def test_the_hook_of_a_run_weights_the_priors_by_the_ppo_envs_start_goal_distance():
    """What run() builds its one hook from (experiment.prior_hook on the excavator env run() makes, no stand-ins):
    w_D = w_S = 1/||G - B_0|| of that env under prior_weights=start_distance, in each setting's hook state, and the
    goal bonus as the prior terms' absorbing value only with goal_bonus_priors. (The hook's reward with these
    weights is tests/test_reward_hook.py's.)"""
    from jaxprior.envs.excavator.env import ExcavatorEnv
    from jaxprior.reward import experiment, operators

    cfg = RewardExperimentConfig(goal_bonus=100.0, goal_bonus_priors=True, prior_weights="start_distance")
    env = ExcavatorEnv(experiment.ppo_env_config(cfg), engine=operators.engine_params(cfg.calibration))
    d0 = float(np.linalg.norm(np.asarray(env.goal) - np.asarray(env.start)))
    assert 5.0 < d0 < 20.0  # the course's start-goal distance, metres (d0 of R_G = 1 - d/d0)
    hook = experiment.prior_hook(None, cfg, env, "task")
    for setting, used in (("task", (0, 0)), ("dynamic", (1, 0)), ("safety", (0, 1)), ("dynamic_safety", (1, 1))):
        np.testing.assert_allclose(np.asarray(hook.state_for(setting)["weights"]), np.array(used) / d0, rtol=1e-6)
    assert hook.goal_value == 100.0
    plain = RewardExperimentConfig(goal_bonus=100.0)  # goal bonus in the env only, Eq. 2.6's weights of one
    hook = experiment.prior_hook(None, plain, env, "task")
    assert hook.goal_value == 0.0
    np.testing.assert_array_equal(np.asarray(hook.state_for("dynamic_safety")["weights"]), [1.0, 1.0])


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
