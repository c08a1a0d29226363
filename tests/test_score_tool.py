"""`jaxprior reward score`: per-step terms, learned score, marked mistakes, plot."""

import json
import pathlib

import jax
import numpy as np
import pytest

import experiments
from jaxprior.reward import cli, kl_reward
from jaxprior.reward.dataset import split_experts
from synthetic_operators import write_synthetic_dataset
from jaxprior.reward.score_tool import low_segments


def main(argv):
    return cli.main(["score", *argv], experiments.presets("reward"))


def test_low_segments():
    v = np.array([1, -1, -1, -1, 0.5, -1, -1, -1, -1, 1])
    assert low_segments(v, offset=10) == [(11, 13), (15, 18)]
    assert low_segments(v, offset=0, min_len=4) == [(5, 8)]


@pytest.fixture(scope="module")
def prior_and_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("ds")
    ds = write_synthetic_dataset(d, n_expert=7, n_novice=6, steps=(120, 200), seed=0)
    split = split_experts(ds, 5, seed=0)
    prior, _ = kl_reward.fit_expert_prior(ds, split, key=jax.random.PRNGKey(0), epochs=8, batch_size=32, lr=3e-3, stride=4)
    path = kl_reward.save_prior(d / "prior.npz", prior)
    return ds, split, path


def test_score_cli_feedback_expert_vs_novice(prior_and_data, tmp_path, capsys):
    ds, split, prior_path = prior_and_data
    out = {}
    for kind, sid in (("expert", split.heldout[0]), ("novice", ds.novice_ids[0])):
        png = tmp_path / f"{kind}.png"
        assert main([str(ds[sid].path), "--prior", str(prior_path), "--plot", str(png), "--json"]) == 0
        lines = capsys.readouterr().out.strip().splitlines()
        out[kind] = json.loads(lines[-1])
        assert png.stat().st_size > 0
        assert f"session {sid}" in lines[0]
    e, n = out["expert"], out["novice"]
    assert e["learned_score"] > n["learned_score"]
    assert len(e["per_step"]["safety"]) == e["steps"]
    assert len(e["per_step"]["dynamic"]) == e["steps"] - 31
    assert all(-1.0 <= x <= 1.0 for x in n["per_step"]["safety"])
    assert n["table_2_2_score"] == ds.index[ds.novice_ids[0]].score
    # the novice's marked mistakes are where the reward fell below 0, and they name the infractions there
    assert n["mistakes"] and all(m["min_reward"] < 0 for m in n["mistakes"])


def test_score_cli_errors_name_the_file(tmp_path, capsys):
    bad = tmp_path / "s.csv"
    bad.write_text("step,time_s\n0,0\n")
    assert main([str(bad), "--prior", str(tmp_path / "missing.npz")]) == 2
    assert str(bad) in capsys.readouterr().err


def test_fit_priors_verb_writes_what_score_needs_and_never_overwrites(prior_and_data, tmp_path, capsys):
    ds, split, _ = prior_and_data
    out = tmp_path / "priors"
    argv = ["fit-priors", "--dataset", str(ds.directory), "--out", str(out), "--no-progress",
            "prior_epochs=2", "prior_stride=4", "prior_batch_size=32", "bootstrap=50"]
    assert cli.main(argv, experiments.presets("reward")) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "ROC AUC" in line and "2 experts / 6 novices" in line
    sep = json.loads((out / "separation.json").read_text())
    assert sep["n_expert"] == 2 and len(sep["roc_auc_ci"]) == 2 and set(sep["sessions"]) == set(split.evaluation)
    for name in ("separation_roc.png", "separation_scatter.png"):
        assert (out / name).stat().st_size > 1000
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert cli.main(argv, experiments.presets("reward")) == 2  # a prior is there: refused, nothing touched
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0] and "prior.npz" in err[0]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    sid = split.heldout[0]
    assert main([str(ds[sid].path), "--prior", str(out / "prior.npz"), "--plot", str(tmp_path / "e.png")]) == 0
    assert "learned score" in capsys.readouterr().out


def test_score_without_a_prior_says_how_to_make_one(prior_and_data, tmp_path, capsys):
    ds, split, _ = prior_and_data
    assert main([str(ds[split.heldout[0]].path), "--prior", str(tmp_path / "none" / "prior.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "prior file not found" in err[0] and "reward fit-priors" in err[0]


def test_prior_and_session_calibrations_must_agree(prior_and_data, tmp_path, capsys):
    """A prior records the calibration of the dataset it was fitted on; `score` and `fit-priors` refuse another."""
    import shutil

    ds, split, prior_path = prior_and_data
    assert kl_reward.prior_calibration(prior_path) is None  # the synthetic dataset has no operator record
    sim = tmp_path / "simulated"
    sim.mkdir()
    session = pathlib.Path(shutil.copy(ds[split.heldout[0]].path, sim))
    (sim / "operators.json").write_text(json.dumps({"seed": 0, "calibration": "thesis"}))
    prior = kl_reward.load_prior(prior_path)
    for cal, rc in (("uncalibrated", 2), ("thesis", 0)):
        path = kl_reward.save_prior(tmp_path / f"prior_{cal}.npz", prior, calibration=cal)
        assert kl_reward.prior_calibration(path) == cal
        png = tmp_path / f"{cal}.png"
        assert main([str(session), "--prior", str(path), "--plot", str(png)]) == rc
        out, err = capsys.readouterr()
        if rc:
            assert len(err.strip().splitlines()) == 1 and "calibration=uncalibrated" in err and "calibration=thesis" in err
            assert not png.exists()
        else:
            assert "prior fitted on calibration=thesis" in out.splitlines()[0]
    # fit-priors on a dataset of another calibration than the config's: one line, nothing written
    data = tmp_path / "data"
    shutil.copytree(ds.directory, data)
    (data / "operators.json").write_text(json.dumps({"seed": 0, "calibration": "uncalibrated"}))
    out_dir = tmp_path / "priors"
    assert cli.main(["fit-priors", "--dataset", str(data), "--out", str(out_dir), "--no-progress"],
                    experiments.presets("reward")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "calibration=uncalibrated" in err[0] and "calibration=thesis" in err[0]
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_a_prior_of_a_slower_agent_rate_scores_and_refits_at_that_rate(prior_and_data, tmp_path, capsys):
    """A prior records the agent rate (frames per step) of its sessions; `score` resamples a session to it,
    and a run directory's prior of another rate is refused, not reused."""
    from jaxprior.reward import experiment
    from jaxprior.reward.experiment import RewardExperimentConfig

    ds, split, prior_path = prior_and_data
    assert kl_reward.prior_frames_per_step(prior_path) == 1
    slow = kl_reward.save_prior(tmp_path / "prior5.npz", kl_reward.load_prior(prior_path), frames_per_step=5)
    assert kl_reward.prior_frames_per_step(slow) == 5
    session = ds[split.heldout[0]]
    assert main([str(session.path), "--prior", str(slow), "--plot", str(tmp_path / "s.png"), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    fb = json.loads(lines[-1])
    assert fb["frames_per_step"] == 5 and fb["steps"] == -(-session.steps // 5) == len(fb["per_step"]["safety"])
    assert "steps of 5 frames" in lines[0]
    # 120-200-row synthetic sessions leave 24-40 rows at 5 frames per step: few windows, so a small batch
    cfg = RewardExperimentConfig(n_train_experts=5, prior_epochs=2, prior_stride=1, prior_batch_size=2, bootstrap=0,
                                 frames_per_step=5)
    out = tmp_path / "run"
    _, info = experiment.fit_priors(ds, cfg, out, show_progress=False)
    assert info["frames_per_step"] == 5 and kl_reward.prior_frames_per_step(out / "prior.npz") == 5
    with pytest.raises(ValueError, match="at 5 frame.s. per step.*frames_per_step=1"):
        experiment.fit_priors(ds, RewardExperimentConfig(n_train_experts=5), out, show_progress=False)


def test_score_writes_beside_the_prior_and_runs_again(prior_and_data, tmp_path, capsys, monkeypatch):
    """Issue #33.6: without --plot the plot goes to feedback/ beside the prior, never into the dataset, and the
    same score runs again (it replaces its own plot); the plot labels both axes and names every line and shade."""
    import shutil

    from matplotlib.figure import Figure

    from jaxprior.core.reporting import figure_problems

    ds, split, prior_path = prior_and_data
    prior = tmp_path / "run" / "prior.npz"
    prior.parent.mkdir()
    shutil.copy(prior_path, prior)
    session = ds[ds.novice_ids[0]].path
    before = sorted(p.name for p in pathlib.Path(session).parent.iterdir())
    saved = []
    original = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (saved.append(self), original(self, *a, **k))[1])
    for _ in range(2):
        assert main([str(session), "--prior", str(prior)]) == 0
    png = tmp_path / "run" / "feedback" / (pathlib.Path(session).stem + ".feedback.png")
    assert f"plot: {png}" in capsys.readouterr().out and png.stat().st_size > 0
    assert sorted(p.name for p in pathlib.Path(session).parent.iterdir()) == before
    assert figure_problems(saved[-1]) == [] and saved[-1].axes[0].get_ylabel()
