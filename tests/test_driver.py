"""Driver: exact resume, NaN guard keeping the last good checkpoint, refusal of mismatched resumes."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.checkpoint import CheckpointError, Checkpointer
from jaxprior.core.reporting import read_metrics
from jaxprior.core.ppo import Hook, PPOConfig, make_train
from jaxprior.core.driver import NonFiniteError, run_ppo
from jaxprior.envs.toy import PointEnv

CFG = PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=2, episode_length=20,
                total_env_steps=8 * 8 * 12, updates_per_chunk=3, eval_envs=4)


def _params(state):
    return [np.asarray(x) for x in jax.tree.leaves(state.params)]


def test_interrupted_and_resumed_run_is_bit_identical(tmp_path):
    ppo = make_train(CFG, PointEnv())
    cfg_dict = {"ppo": {"num_envs": 8}, "seed": 0}
    full = run_ppo(ppo, run_dir=tmp_path / "full", seed=0, config_dict=cfg_dict, show_progress=False)
    part = run_ppo(ppo, run_dir=tmp_path / "cut", seed=0, config_dict=cfg_dict, show_progress=False,
                   stop_after_updates=7)  # not a multiple of updates_per_chunk: the run must stop mid-chunk
    assert part["updates"] == 7 and "eval" not in part
    # a fresh PPO object, as in a new process
    resumed = run_ppo(make_train(CFG, PointEnv()), run_dir=tmp_path / "cut", seed=0, config_dict=cfg_dict,
                      resume=True, show_progress=False)
    assert resumed["updates"] == full["updates"] == 12
    for a, b in zip(_params(full["state"]), _params(resumed["state"])):
        np.testing.assert_array_equal(a, b)
    rows_full = read_metrics(tmp_path / "full" / "metrics.jsonl")
    rows_res = read_metrics(tmp_path / "cut" / "metrics.jsonl")
    assert [r["step"] for r in rows_res] == list(range(1, 13))
    assert json.dumps(rows_full, sort_keys=True) == json.dumps(rows_res, sort_keys=True)
    assert full["eval"] == resumed["eval"]


def test_starting_over_an_existing_run_requires_resume(tmp_path):
    ppo = make_train(CFG, PointEnv())
    run_ppo(ppo, run_dir=tmp_path, seed=0, config_dict={"a": 1}, show_progress=False, stop_after_updates=3)
    with pytest.raises(FileExistsError, match="--resume"):
        run_ppo(ppo, run_dir=tmp_path, seed=0, config_dict={"a": 1}, show_progress=False)
    with pytest.raises(CheckpointError, match="a"):
        run_ppo(ppo, run_dir=tmp_path, seed=0, config_dict={"a": 2}, resume=True, show_progress=False)


def test_resume_without_checkpoint_names_the_path(tmp_path):
    ppo = make_train(CFG, PointEnv())
    with pytest.raises(CheckpointError, match=str(tmp_path / "checkpoints")):
        run_ppo(ppo, run_dir=tmp_path, seed=0, config_dict={}, resume=True, show_progress=False)


class PoisonHook(Hook):
    """Injects a NaN reward from PPO update 5 on (counted in its own state)."""

    name = "poison"

    def init(self, key, env):
        return jnp.zeros((), jnp.int32)

    def reward(self, state, carry, step):
        r = jnp.where(state >= 4, jnp.nan, 0.0) * jnp.ones_like(step.reward)
        return carry, r, {}

    def update(self, state, batch, key):
        return state + 1, {}


def test_nan_stops_the_run_naming_update_and_metric_and_keeps_last_good_checkpoint(tmp_path):
    ppo = make_train(CFG, PointEnv(), hooks=[PoisonHook()])
    with pytest.raises(NonFiniteError) as err:
        run_ppo(ppo, run_dir=tmp_path, seed=0, config_dict={}, show_progress=False)
    msg = str(err.value)
    assert "PPO update 5" in msg and "(update 3)" in msg, msg
    assert "poison/reward=nan" in msg and " reward=nan" in msg, msg
    ckpt = Checkpointer(tmp_path / "checkpoints")
    assert ckpt.latest_step() == 3  # the chunk holding update 5 (updates 4-6) was never saved
    rows = read_metrics(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [1, 2, 3]
