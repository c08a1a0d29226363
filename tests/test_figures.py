"""Every figure ``make demo`` writes says what it draws (issue #33.6), read from matplotlib's artist tree.

Each test hooks :meth:`matplotlib.figure.Figure.savefig`, calls the function that writes a demo figure on a small
output in the format the demo hands it, and checks the saved figure with
:func:`jaxprior.core.reporting.figure_problems` (something drawn in every panel, a title, both axis labels, a
legend naming every line, band and marker) plus what that figure's title or axes claim (the number of settings
and seeds, the x-axis unit). Each takes well under a second once matplotlib is imported.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest
from matplotlib.figure import Figure

from jaxprior.core.reporting import MetricsLogger, figure_problems


@pytest.fixture
def saved(monkeypatch):
    """``{file name: Figure}`` of every figure saved while the test runs."""
    figures = {}
    original = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        figures[pathlib.Path(fname).name] = self
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figures


def _assert_says_what_it_draws(fig):
    assert figure_problems(fig) == []


def test_figure_problems_finds_what_a_figure_leaves_unsaid():
    """The checker itself: empty axes, a missing label, an unexplained dashed line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure()
    FigureCanvasAgg(fig)
    empty, unlabelled = fig.subplots(1, 2)
    empty.set_title("speed-up")
    unlabelled.plot([0, 1], [0, 1], label="stride")
    unlabelled.axhline(0.5, ls="--", c="k")
    unlabelled.legend()
    unlabelled.set_title("curves")
    problems = figure_problems(fig)
    assert any("'speed-up': draws nothing" in p for p in problems)
    assert any("'curves': no x-axis label" in p for p in problems)
    assert any("'curves': 1 drawn element(s) not named" in p for p in problems)


def _ppo_rows(n=6, batch=512):
    return [{"step": i, "env_steps": float(i * batch), "episode_return": float(10 * i), "value_loss": 1.0 / i,
             "entropy": 0.5} for i in range(1, n + 1)]


def test_run_curves_use_env_steps(tmp_path, saved):
    """The demo's PPO learning curve (and every run curve drawn by plot_metrics) is drawn against env steps."""
    from jaxprior import demo

    with MetricsLogger(tmp_path / "ppo", tensorboard=False) as log:
        for row in _ppo_rows():
            log.log(row["step"], {k: v for k, v in row.items() if k != "step"})
    demo._ppo_figure(tmp_path / "ppo", tmp_path / "ppo_learning_curve.png", "inverted_pendulum")
    fig = saved["ppo_learning_curve.png"]
    _assert_says_what_it_draws(fig)
    assert fig.axes[-1].get_xlabel() == "env steps"
    assert max(fig.axes[0].get_lines()[0].get_xdata()) == 6 * 512


def test_vq_figure_of_the_demo(tmp_path, saved):
    from jaxprior import demo

    rng = np.random.default_rng(0)
    codes, slice_id = rng.normal(size=(32, 2)), np.repeat([0, 1, -1, -1], 8)
    demo._vq_figure(rng.normal(size=(64, 2)) - 2, rng.normal(size=(64, 2)) + 2, codes, slice_id,
                    np.linspace(1, 0.1, 60), np.linspace(1, 0.2, 60), tmp_path / "vq_growing_codebook.png")
    _assert_says_what_it_draws(saved["vq_growing_codebook.png"])


@pytest.mark.parametrize("seeds", [1, 2])
def test_fig_2_12_names_the_settings_and_seeds_drawn(tmp_path, saved, seeds):
    """The demo trains 2 settings with 1 seed: the title says so, and a band (min-max over seeds) is drawn, and
    named, only with several seeds. Fails on a title claiming 'the four reward settings; band = range over seeds'."""
    from jaxprior.reward.experiment import plot_fig_2_12

    steps = [512.0, 1024.0]
    run = lambda s: {"env_steps": steps, "prior/goal_distance": [5.0 + s, 4.0], "prior/dynamic_reward": [0.1, 0.2],
                     "prior/safety_reward": [0.3, 0.4]}
    curves = {"task": [run(s) for s in range(seeds)], "dynamic_safety": [run(s) for s in range(seeds)]}
    plot_fig_2_12(curves, tmp_path / "fig_2_12.png")
    fig = saved["fig_2_12.png"]
    _assert_says_what_it_draws(fig)
    title = fig._suptitle.get_text()
    assert "2 reward settings (task, dynamic_safety)" in title and "four" not in title
    assert (f"{seeds} seed{'s' if seeds > 1 else ''} each") in title
    assert ("band" in title) == (seeds > 1)
    assert all(ax.get_xlabel() == "env steps" for ax in fig.axes)


def test_separation_figures(tmp_path, saved):
    from jaxprior.reward.experiment import plot_separation

    rng = np.random.default_rng(0)
    sessions = {f"operator_{i:03d}": {"expert": i < 4, "table_2_2_score": float(-10 * i),
                                      "learned": {k: float(rng.normal()) for k in ("combined", "dynamic", "safety")}}
                for i in range(10)}
    sep = {"roc_auc": 0.7, "roc_auc_dynamic": 0.6, "roc_auc_safety": 0.8, "n_expert": 4, "n_novice": 6,
           "spearman": 0.5, "aggregate": "total"}
    plot_separation(sessions, sep, tmp_path / "separation_roc.png", tmp_path / "separation_scatter.png")
    for name in ("separation_roc.png", "separation_scatter.png"):
        _assert_says_what_it_draws(saved[name])


def test_dart_losses_are_per_epoch_with_integer_ticks(tmp_path, saved):
    """``dart/losses.png``: the x-axis says epoch (as the title does) and its ticks are whole epochs. Fails on
    'x axis: epoch' in the title over an axis labelled 'step' with a tick at 2.5."""
    import experiments
    from jaxprior.dart import experiment as dart

    cfg = experiments.get("dart", "demo")
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        for epoch in range(1, 5):
            log.log(epoch, {"tokenizer/total": 1.0 / epoch, "world_model/loss": 2.0 / epoch,
                            "actor_critic/loss": 0.1 * epoch, "collect/return": -21.0, "env_steps": 250.0 * min(epoch, 2)})
    summary = {"eval_mean": -21.0, "eval_returns": [-21.0], "env_steps": 500, "epochs": 4,
               "timings": {"train_s": 1.0, "eval_s": 1.0, "total_s": 2.0}}
    dart._write_report(tmp_path, cfg, summary)
    fig = saved["losses.png"]
    _assert_says_what_it_draws(fig)
    assert "epoch" in fig.axes[-1].get_xlabel() and "500 env steps" in fig.axes[-1].get_xlabel()
    fig.canvas.draw()
    ticks = [t for t in fig.axes[-1].get_xticks() if 1 <= t <= 4]
    assert ticks and all(float(t).is_integer() for t in ticks), ticks


def test_stride_figures(tmp_path, saved):
    """The STRIDE figures of ``stride train``'s demo run: Fig. 4.5 says there is nothing to draw when no baseline
    has a ratio (it was empty axes); the curves name the dashed success thresholds and the dotted minimum, and
    are drawn against env steps; forgetting, reuse matrix, skill trace and usage say what they draw."""
    from jaxprior.stride import analysis

    names = ["Run", "Walk"]
    analysis.plot_speedup([{"behaviour": n, "speedup_vs_amp_scratch": None, "censored_vs_amp_scratch": None}
                           for n in names], names, ["stride", "amp_scratch"], tmp_path / "speedup.png")
    fig = saved["speedup.png"]
    _assert_says_what_it_draws(fig)
    assert "no speed-up to draw" in fig.axes[0].get_title()
    analysis.plot_speedup([{"behaviour": "Run", "speedup_vs_amp_scratch": 2.0, "censored_vs_amp_scratch": False},
                           {"behaviour": "Walk", "speedup_vs_amp_scratch": 1.5, "censored_vs_amp_scratch": True}],
                          names, ["stride", "amp_scratch"], tmp_path / "speedup.png")
    _assert_says_what_it_draws(saved["speedup.png"])
    assert any("censored" in t.get_text() for t in saved["speedup.png"].axes[0].get_legend().get_texts())

    keys = ["amp/style_reward", "amp/task_reward", "episode_length"]
    series = {(m, n): [{"step": i, "env_steps": 1024.0 * i, **{k: 0.1 * i for k in keys}} for i in range(1, 6)]
              for m in ("stride", "amp_scratch") for n in names}
    analysis.plot_training_curves(series, names, ["stride", "amp_scratch"], keys,
                                  {"amp/style_reward": 0.0, "amp/task_reward": 0.3, "episode_length": 180.0}, 2,
                                  tmp_path / "curves.png")
    fig = saved["curves.png"]
    _assert_says_what_it_draws(fig)
    legend = {t.get_text() for t in fig.legends[0].get_texts()}
    assert {"stride", "amp_scratch", "success threshold", "no success before update 2"} <= legend
    assert all(ax.get_xlabel() == "env steps" for ax in fig.axes)

    forgetting = {m: [{"behaviour_index": 1, "after_index": a, "style": 0.5} for a in (1, 2)]
                  for m in ("stride", "amp_scratch")}
    analysis.plot_forgetting(forgetting, names, tmp_path / "forgetting.png")
    _assert_says_what_it_draws(saved["forgetting.png"])
    analysis.plot_reuse_matrix(np.array([[1.0, 0.0], [0.4, 0.6]]), tmp_path / "reuse_matrix.png", names, names)
    _assert_says_what_it_draws(saved["reuse_matrix.png"])
    records = [{"step": t, "slice": t // 5, "code": t // 3, "code_name": f"c{t // 3}"} for t in range(10)]
    analysis.plot_skill_trace(records, tmp_path / "skill_trace.png", weights=np.full((10, 2), 0.5), slice_names=names)
    _assert_says_what_it_draws(saved["skill_trace.png"])
    usage = analysis.usage_over_training([2, 4], np.array([[3, 1, 0, 0], [5, 2, 2, 1]]), slice_ids=np.array([0, 0, 1, 1]))
    analysis.plot_usage(usage, tmp_path / "usage_slices.png", by="slice", names=names)
    _assert_says_what_it_draws(saved["usage_slices.png"])
