"""`jaxprior reward VERB` (grammar, one-line errors, the run-dir rule) and the Table 2.6 evaluation rollout."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import experiments
from jaxprior.core.driver import RunDirError
from jaxprior.core.env import EnvState
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.envs.excavator.events import COUNTERS
from jaxprior.reward import cli
from jaxprior.reward.experiment import EVAL_INFO, Evaluator, RewardExperimentConfig, has_checkpoint, open_experiment

PRESETS = experiments.presets("reward")


def reward(*argv):
    return cli.main(list(argv), PRESETS)


def test_verbs_presets_and_help_config(capsys):
    assert set(cli.VERBS) == {"make-dataset", "train", "fit-priors", "score", "sweep", "presets"}
    assert reward("presets") == 0
    out = capsys.readouterr().out
    assert "cpu" in out and "paper" in out and "Whole pipeline" in out
    assert reward("train", "--help-config") == 0
    assert "prior_epochs" in capsys.readouterr().out
    assert reward("train", "--preset", "paper", "--set", "prior_epochs=3", "--help-config") == 0
    assert reward("fly") == 2
    assert "score" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (("make-dataset", "--out", "X", "--operators", "0"), "--operators must be >= 1"),
    (("make-dataset", "--out", "X", "--max-steps", "10"), "--max-steps must be in"),
    (("train", "--preset", "gpu"), "unknown preset"),
    (("train", "settings=(task,both)"), "dynamic_safety"),
])
def test_bad_input_is_one_line(argv, words, capsys):
    assert reward(*argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "Traceback" not in err[0]


def test_train_run_dir_rule(tmp_path, capsys):
    started = tmp_path / "started"
    (started / "ppo").mkdir(parents=True)
    assert reward("train", "--run-dir", str(started), "--no-progress") == 2
    assert "--resume" in capsys.readouterr().err
    assert reward("train", "--run-dir", str(tmp_path / "empty"), "--resume", "--no-progress") == 2
    assert "nothing to resume" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert reward("train", "--run-dir", str(tmp_path / "file"), "--no-progress") == 2
    assert "is a file" in capsys.readouterr().err


def test_open_experiment_resumes_only_its_own_config(tmp_path):
    cfg = RewardExperimentConfig(operators=12)
    (tmp_path / "run" / "dataset").mkdir(parents=True)  # a dataset of `reward make-dataset` is input, not a run
    out = open_experiment(tmp_path / "run", cfg, resume=False)
    assert json.loads((out / "config.json").read_text())["operators"] == 12
    with pytest.raises(RunDirError, match="already holds a started run"):
        open_experiment(out, cfg, resume=False)
    assert open_experiment(out, cfg, resume=True) == out
    with pytest.raises(RunDirError, match="operators"):
        open_experiment(out, RewardExperimentConfig(operators=13), resume=True)
    assert not has_checkpoint(out / "ppo" / "task" / "seed0")


class EventEnv:
    """1-D walk carrying the info entries of the Table 2.6 evaluation; it ends when ``|x| > 1``."""

    observation_size = 1
    action_size = 1
    discrete = False

    def _state(self, x, t, total, done):
        info = {k: 10.0 * x + t for k in EVAL_INFO}
        for c in COUNTERS:
            info[f"total_{c}"] = total
        return EnvState(inner=(x, t, total), obs=x[None], reward=-jnp.abs(x), terminated=done, info=info)

    def reset(self, key):
        x = jax.random.uniform(key, (), minval=-0.5, maxval=0.5)
        return self._state(x, jnp.zeros(()), jnp.zeros(()), jnp.zeros(()))

    def step(self, state, action):
        x, t, total = state.inner
        x = x + 0.3 * jnp.clip(action[0], -1, 1)
        total = total + (jnp.abs(x) > 0.8)
        return self._state(x, t + 1, total, (jnp.abs(x) > 1.0).astype(jnp.float32))


def test_evaluator_is_the_first_episode_of_the_mode_policy_and_compiles_once():
    cfg = PPOConfig(num_envs=4, rollout_length=8, num_minibatches=2, update_epochs=1, episode_length=12,
                    total_env_steps=4 * 8, updates_per_chunk=1)
    env = EventEnv()
    ppo = make_train(cfg, env)
    state = jax.jit(ppo.init)(jax.random.PRNGKey(0))
    state = state.replace(params=jax.tree.map(lambda p: p + 0.5, state.params))  # a policy that walks off
    evaluator = Evaluator(ppo)
    key = jax.random.PRNGKey(3)
    got = evaluator.evaluate(state, key, 5)
    assert evaluator.evaluate(state, key, 5) == got
    assert list(evaluator.compiled) == [5] and evaluator.compiled[5]._cache_size() == 1

    # the same episodes stepped one world at a time on the host (the worlds' keys as vec_reset splits them)
    act = jax.jit(lambda obs: ppo.act(state.params, state.obs_stats, obs[None])[0])
    step = jax.jit(env.step)
    finals, lengths = [], []
    for world_key in jax.random.split(jax.random.split(key)[0], 5):
        s = env.reset(world_key)
        for t in range(cfg.episode_length):
            s = step(s, act(s.obs))
            if s.terminated > 0 or t == cfg.episode_length - 1:
                break
        finals.append(s.info)
        lengths.append(t + 1)
    assert min(lengths) < cfg.episode_length  # some worlds end early: their first episode end is recorded
    mean = lambda k: float(np.mean([f[k] for f in finals]))  # noqa: E731
    np.testing.assert_allclose(got["engine_torque_avg_pct"], mean("engine_torque_avg_pct"),
                               rtol=1e-5)
    np.testing.assert_allclose(got["total_infractions"], len(COUNTERS) * mean("total_balls_knocked"), rtol=1e-5)
    np.testing.assert_allclose(got["final_goal_distance"], mean("bucket_goal_distance"), rtol=1e-5)
    assert got["success_rate"] == pytest.approx(mean("success"), rel=1e-5)

    # eval_policy=sample: actions drawn as in training, reproducible for a key, another key other episodes
    sampled = Evaluator(ppo, sample=True)
    a = sampled.evaluate(state, key, 5)
    assert sampled.evaluate(state, key, 5) == a and a != got
    assert sampled.evaluate(state, jax.random.PRNGKey(4), 5) != a
    assert sampled.compiled[5]._cache_size() == 1


def test_make_dataset_never_writes_over_existing_files(tmp_path, capsys):
    import experiments
    from jaxprior.reward.cli import main

    out = tmp_path / "dataset"
    out.mkdir()
    (out / "index.csv").write_text("kept\n")
    assert main(["make-dataset", "--out", str(out), "--operators", "2"], experiments.presets("reward")) == 2
    err = capsys.readouterr().err
    assert "already holds files" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert (out / "index.csv").read_text() == "kept\n" and sorted(p.name for p in out.iterdir()) == ["index.csv"]
    (tmp_path / "f").write_text("x")
    assert main(["make-dataset", "--out", str(tmp_path / "f")], experiments.presets("reward")) == 2
    assert "is a file" in capsys.readouterr().err and (tmp_path / "f").read_text() == "x"


def test_train_refuses_a_dataset_of_another_population(tmp_path, capsys):
    """A simulated dataset in the run dir (e.g. from the README's make-dataset line) must be the population the
    config draws; otherwise `reward train` says so instead of silently training on it."""
    from synthetic_operators import write_synthetic_dataset

    data = tmp_path / "run" / "dataset"
    write_synthetic_dataset(data, n_expert=3, n_novice=2, steps=(60, 80), seed=0)
    (data / "operators.json").write_text(json.dumps({"seed": 0, "params": {"skill": [0.5] * 5}}))
    before = {p.name: p.read_bytes() for p in data.iterdir()}
    assert reward("train", "--run-dir", str(tmp_path / "run"), "--no-progress") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "5 operators" in err[0] and "operators=40" in err[0]
    assert {p.name: p.read_bytes() for p in data.iterdir()} == before
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["dataset"]  # no config.json: no --resume needed


def test_train_refuses_a_dataset_simulated_before_the_calibration(tmp_path, capsys):
    """Same operator count and seed, but an operators.json without a calibration name (written before the operators
    were calibrated to Table 2.6) or with another one: `reward train` refuses it in one line naming both."""
    from synthetic_operators import write_synthetic_dataset

    data = tmp_path / "run" / "dataset"
    write_synthetic_dataset(data, n_expert=3, n_novice=2, steps=(60, 80), seed=0)
    cases = (({"seed": 0, "params": {"skill": [0.5] * 40}}, (), "calibration=uncalibrated", "calibration=thesis"),
             ({"seed": 0, "calibration": "thesis", "params": {"skill": [0.5] * 40}}, ("calibration=uncalibrated",),
              "calibration=thesis", "calibration=uncalibrated"))
    for meta, keys, made, asked in cases:
        (data / "operators.json").write_text(json.dumps(meta))
        before = {p.name: p.read_bytes() for p in data.iterdir()}
        assert reward("train", "--run-dir", str(tmp_path / "run"), "--no-progress", *keys) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"simulated with {made}" in err[0] and f"asks for {asked}" in err[0], err
        assert {p.name: p.read_bytes() for p in data.iterdir()} == before
        assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["dataset"]
    # a dataset is the run's input once the config names its calibration, with the constants the code has now
    import dataclasses

    from jaxprior.reward import operators
    from jaxprior.reward.experiment import RewardExperimentConfig, check_population

    engine = dataclasses.asdict(operators.engine_params("thesis"))
    meta = {"seed": 0, "calibration": "thesis", "engine": engine, "params": {"skill": [0.5] * 40},
            "parameter_ranges": {k: list(v) for k, v in operators.parameter_ranges("thesis").items()}}
    (data / "operators.json").write_text(json.dumps(meta))
    check_population(data, RewardExperimentConfig(calibration="thesis"))
    meta["engine"] = {**engine, "idle_rpm": 900.0}  # same name, other constants: refused, naming the constant
    (data / "operators.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"other engine \(idle_rpm: 900.0 there, 800.0 now\)"):
        check_population(data, RewardExperimentConfig(calibration="thesis"))
