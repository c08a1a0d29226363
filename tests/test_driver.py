"""Driver: exact resume, NaN guard keeping the last good checkpoint, refusal of mismatched resumes."""

import dataclasses
import json
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.checkpoint import CheckpointError, Checkpointer
from jaxprior.core.config import field
from jaxprior.core.reporting import read_metrics
from jaxprior.core.ppo import Hook, PPOConfig, make_train
from jaxprior.core.driver import NonFiniteError, RunDirError, run_ppo
from jaxprior.envs.toy import PointEnv

CFG = PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=2, episode_length=20,
                total_env_steps=8 * 8 * 12, updates_per_chunk=3, eval_envs=4)


@dataclasses.dataclass(frozen=True)
class Run:
    """A run config whose PPO budget may grow on resume, as ``jaxprior ppo train``'s."""

    seed: int = field(0, doc="seed")
    ppo: PPOConfig = field(factory=lambda: CFG, doc="PPO")
    RESUME_BUDGET: ClassVar[dict] = {"ppo.total_env_steps": "env_steps"}


@dataclasses.dataclass(frozen=True)
class Length:
    total: int = field(6, doc="iterations to run", low=0)
    log_every: int = field(1, doc="a cadence that changes nothing trained", low=1, inert=True)


@dataclasses.dataclass(frozen=True)
class Counter:
    """The counter loop's config; ``run.total`` is not a budget here (a resume may not change it)."""

    a: int = field(1, doc="a key a resume may not change")
    run: Length = field(factory=Length, doc="the run's length")


@dataclasses.dataclass(frozen=True)
class GrowingCounter(Counter):
    """The same config with ``run.total`` a budget counted by the checkpoint metadata's ``done``."""

    RESUME_BUDGET: ClassVar[dict] = {"run.total": "done"}


def _params(state):
    return [np.asarray(x) for x in jax.tree.leaves(state.params)]


@pytest.mark.default_codegen  # bit-identical under XLA's default CPU code generator (tests/conftest.py)
def test_interrupted_and_extended_run_is_bit_identical_to_the_longer_run(tmp_path):
    ppo = make_train(CFG, PointEnv())
    cfg_dict = Run()
    full = run_ppo(ppo, run_dir=tmp_path / "full", seed=0, config_dict=cfg_dict, show_progress=False)
    # A shorter budget of 9 updates, interrupted after 7 (not a multiple of updates_per_chunk: mid-chunk) ...
    short = dataclasses.replace(CFG, total_env_steps=8 * 8 * 9)
    part = run_ppo(make_train(short, PointEnv()), run_dir=tmp_path / "cut", seed=0, config_dict=Run(ppo=short),
                   show_progress=False, stop_after_updates=7)
    assert part["updates"] == 7 and "eval" not in part
    with Checkpointer(tmp_path / "cut" / "checkpoints") as ckpt:
        wall_at_7 = ckpt.restore_metadata(7)["train_wall_s"]
    assert 0.0 < wall_at_7 <= part["train_wall_s"] == part["wall_s"]
    # ... then resumed with the budget raised to 12 updates (a fresh PPO object, as in a new process): it goes on
    # from update 7 to 12 exactly as the run that had the larger budget from the start.
    with pytest.raises(RunDirError, match=r"ppo.total_env_steps = 320: the run has already done 448 .*>= 448"):
        run_ppo(ppo, run_dir=tmp_path / "cut", seed=0, config_dict=Run(ppo=dataclasses.replace(CFG, total_env_steps=320)),
                resume=True, show_progress=False)
    resumed = run_ppo(make_train(CFG, PointEnv()), run_dir=tmp_path / "cut", seed=0, config_dict=cfg_dict,
                      resume=True, show_progress=False)
    assert resumed["updates"] == full["updates"] == 12 and resumed["updates_this_call"] == 5
    assert resumed["train_wall_s"] == pytest.approx(wall_at_7 + resumed["wall_s"])  # both calls' training time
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


def _fake_loop(tmp_path, advance, total=6, chunk=2):
    """drive() over a counter state with a fake advance (no compilation): the driver's own logic only."""
    from jaxprior.core.driver import drive, open_run
    from jaxprior.core.reporting import MetricsLogger

    ckpt, _ = open_run(tmp_path, resume=False, config_dict={"a": 1})
    logger = MetricsLogger(tmp_path)
    save = lambda c, i, s: c.save(i, {"x": np.asarray(s, np.int32)}, metadata={"config": {"a": 1}})  # noqa: E731
    try:
        return drive(0, advance=advance, done=0, total=total, chunk=chunk, checkpointer=ckpt, save=save,
                     logger=logger, what="fake step")
    finally:
        logger.close()
        ckpt.close()


def test_ctrl_c_names_the_last_checkpoint_in_one_line(tmp_path):
    from jaxprior.core.driver import Interrupted

    def advance(state, n):
        if state >= 4:
            raise KeyboardInterrupt
        return state + n, {"loss": np.zeros(n)}

    with pytest.raises(Interrupted) as err:
        _fake_loop(tmp_path, advance)
    msg = str(err.value)
    assert msg == f"interrupted at fake step 4: the last checkpoint is fake step 4 in {tmp_path / 'checkpoints'}; continue with --resume"
    assert isinstance(err.value, KeyboardInterrupt)


def test_stop_ends_the_run_early_and_checkpoints_there(tmp_path):
    from jaxprior.core.driver import drive, open_run

    ckpt, _ = open_run(tmp_path, resume=False, config_dict={})
    saved = []
    result = drive(0, advance=lambda s, n: (s + n, {"v": np.arange(s, s + n, dtype=float)}), done=0, total=10,
                   chunk=3, checkpointer=ckpt, save=lambda c, i, s: saved.append(i), checkpoint_every=100,
                   stop=lambda s, done, rows: rows[-1]["v"] >= 4)
    ckpt.close()
    assert result.stopped and result.done == 6 and saved == [6] and result.last == {"v": 5.0}


def test_open_run_refuses_files_and_earlier_logs(tmp_path):
    from jaxprior.core.driver import RunDirError, open_run

    (tmp_path / "file").write_text("x")
    with pytest.raises(RunDirError, match="is a file"):
        open_run(tmp_path / "file", resume=False, config_dict={})
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "metrics.jsonl").write_text('{"step": 1}\n')
    with pytest.raises(RunDirError, match="earlier run's metrics.jsonl"):
        open_run(tmp_path / "old", resume=False, config_dict={})
    assert (tmp_path / "old" / "metrics.jsonl").read_text() == '{"step": 1}\n'
    with pytest.raises(RunDirError, match="nothing to resume"):
        open_run(tmp_path / "old", resume=True, config_dict={})


def _counter_run(run_dir, *, total, resume=False, resume_step=None, a=1, log_every=1, budget=False, max_to_keep=3):
    """drive() over a counter state (no compilation) with checkpoints every chunk of 2; the metadata holds the
    config (:class:`GrowingCounter` with ``budget``, else :class:`Counter`) and the count done, as run_ppo's does."""
    from jaxprior.core.config import to_dict
    from jaxprior.core.driver import drive, open_run
    from jaxprior.core.reporting import MetricsLogger

    config = (GrowingCounter if budget else Counter)(a=a, run=Length(total=total, log_every=log_every))
    ckpt, meta = open_run(run_dir, resume=resume, resume_step=resume_step, config_dict=config, max_to_keep=max_to_keep)
    done = 0
    if meta is not None:
        state, _ = ckpt.restore({"x": np.zeros((), np.int32)}, step=meta["step"])
        done = int(state["x"])
    logger = MetricsLogger(run_dir, tensorboard=False, resume_step=done if meta is not None else None)
    save = lambda c, i, s: c.save(i, {"x": np.asarray(s, np.int32)}, metadata={"config": to_dict(config),  # noqa: E731
                                                                                "done": i})
    try:
        return drive(done, advance=lambda s, n: (s + n, {"v": np.arange(s + 1, s + n + 1, dtype=float)}), done=done,
                     total=total, chunk=2, checkpointer=ckpt, save=save, logger=logger), ckpt.all_steps()
    finally:
        logger.close()
        ckpt.close()


def test_resume_step_picks_a_checkpoint_the_corrupt_message_offers(tmp_path):
    from jaxprior.core.checkpoint import CorruptCheckpointError

    _counter_run(tmp_path, total=6)  # checkpoints 2, 4, 6
    for f in (tmp_path / "checkpoints" / "6" / "meta").rglob("*"):
        if f.is_file():
            f.write_bytes(b"\x00garbage")
    with pytest.raises(CorruptCheckpointError) as err:
        _counter_run(tmp_path, total=6, resume=True)
    assert "resume from another step with --resume-step N (available: [2, 4])" in str(err.value)
    with pytest.raises(RunDirError) as err:
        _counter_run(tmp_path, total=6, resume_step=5)
    assert str(err.value) == (f"--resume-step 5: {tmp_path / 'checkpoints'} holds no checkpoint 5; expected one of "
                              "the available steps [2, 4, 6]")
    result, steps = _counter_run(tmp_path, total=6, resume_step=4)  # implies resume; the damaged 6 is replaced
    assert result.done == 6 and steps == [2, 4, 6]
    assert [(r["step"], r["v"]) for r in read_metrics(tmp_path / "metrics.jsonl")] == [(i, float(i)) for i in range(1, 7)]


def test_runs_holding_step_lists_every_runs_steps_when_none_holds_it(tmp_path):
    from jaxprior.core.driver import runs_holding_step

    _counter_run(tmp_path / "a", total=4)
    _counter_run(tmp_path / "b", total=6)
    assert runs_holding_step([tmp_path / "a", tmp_path / "b", tmp_path / "c"], 6) == [tmp_path / "b"]
    with pytest.raises(RunDirError) as err:
        runs_holding_step([tmp_path / "a", tmp_path / "b", tmp_path / "c"], 5)
    assert str(err.value) == (f"--resume-step 5: no run to resume holds checkpoint 5; expected one of the available "
                              f"steps ({tmp_path / 'a'}: [2, 4]; {tmp_path / 'b'}: [2, 4, 6])")


def test_budget_may_grow_on_resume_but_not_fall_below_what_was_done(tmp_path):
    """The rule declared on the config class: its RESUME_BUDGET key may grow, an inert key may change, nothing else."""
    _counter_run(tmp_path, total=6, budget=True)
    with pytest.raises(RunDirError, match="run.total: saved 6, requested 8"):  # not a budget of Counter: a mismatch
        _counter_run(tmp_path, total=8, resume=True)
    with pytest.raises(RunDirError, match=r"run.total = 4: the run has already done 6 \(done of checkpoint 6\).*"
                                          r"expected run.total >= 6"):
        _counter_run(tmp_path, total=4, resume=True, budget=True)
    with pytest.raises(RunDirError, match="a: saved 1, requested 2"):  # other keys are still refused
        _counter_run(tmp_path, total=8, resume=True, budget=True, a=2)
    result, steps = _counter_run(tmp_path, total=10, resume=True, budget=True, log_every=5)  # inert: may change
    assert result.done == 10 and steps == [6, 8, 10]
    assert [r["step"] for r in read_metrics(tmp_path / "metrics.jsonl")] == list(range(1, 11))  # appended
    result, _ = _counter_run(tmp_path, total=10, resume=True, budget=True)  # the same budget: nothing to do
    assert result.done == 10 and result.last == {}
