"""The Gymnasium adapter over jaxprior envs: spaces, seeding, time limit, NumPy outputs, check_env."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from jaxprior.envs.gym_adapter import JaxGymnasiumEnv
from jaxprior.envs.toy import PointEnv

# MJX physics runs ~14x slower at XLA's level 0 (tests/conftest.py); and at the XLA_OPTIMISED level the adapter's
# jit(env.reset) / jit(env.step) of the stock excavator are the programs tests/test_excavator.py compiles, so
# the persistent compilation cache shares them between the two modules.
XLA_OPTIMISED = True


def _check(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Box(-inf, inf) and "no spec" notices are advice, not failures
        check_env(env, skip_render_check=True)


def test_continuous_point_env_passes_check_env():
    env = JaxGymnasiumEnv(PointEnv(), episode_length=20, seed=0)
    assert isinstance(env, gymnasium.Env)
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.observation_space.shape == (2,) and env.observation_space.dtype == np.float32
    _check(env)
    obs, info = env.reset(seed=3)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.shape == (2,)
    assert set(info) == {"distance"} and isinstance(info["distance"], np.floating)
    obs2, reward, terminated, truncated, info = env.step(np.array([0.5], np.float32))
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert obs2[0] == pytest.approx(obs[0] + 0.05, abs=1e-6)  # PointEnv moves x by 0.1 * a
    assert reward == pytest.approx(1.0 - abs(obs2[0]), abs=1e-6)


def test_discrete_point_env_passes_check_env():
    env = JaxGymnasiumEnv(PointEnv(discrete=True), episode_length=10, seed=1)
    assert env.action_space == gymnasium.spaces.Discrete(3)
    _check(env)
    obs, _ = env.reset(seed=0)
    obs2, *_ = env.step(2)  # "right"
    assert obs2[0] == pytest.approx(obs[0] + 0.1, abs=1e-6)
    with pytest.raises(ValueError, match="integer action"):
        env.step(0.5)


def test_time_limit_truncates_and_termination_is_reported():
    env = JaxGymnasiumEnv(PointEnv(), episode_length=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[2:4] for _ in range(5)]
    assert flags == [(False, False)] * 4 + [(False, True)]
    env = JaxGymnasiumEnv(PointEnv(limit=0.15), episode_length=100)
    env.reset(seed=0)
    for _ in range(30):  # pushed off the short line: terminated, never truncated
        _, _, terminated, truncated, _ = env.step(np.ones(1, np.float32))
        if terminated:
            break
    assert terminated and not truncated


def test_seeding_is_reproducible_and_unseeded_resets_continue_the_stream():
    env = JaxGymnasiumEnv(PointEnv(), episode_length=5)
    a, _ = env.reset(seed=7)
    b, _ = env.reset()
    c, _ = env.reset(seed=7)
    d, _ = env.reset()
    np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(b, d)
    assert a[0] != b[0]
    first = JaxGymnasiumEnv(PointEnv(), episode_length=5, seed=11).reset()[0]
    again = JaxGymnasiumEnv(PointEnv(), episode_length=5, seed=11).reset()[0]
    np.testing.assert_array_equal(first, again)  # the constructor's seed drives the first reset


def test_bad_inputs_are_rejected_with_what_was_expected():
    with pytest.raises(ValueError, match="episode_length"):
        JaxGymnasiumEnv(PointEnv(), episode_length=0)
    with pytest.raises(TypeError, match="jaxprior Env"):
        JaxGymnasiumEnv(object(), episode_length=5)
    env = JaxGymnasiumEnv(PointEnv(), episode_length=5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(1,\)"):
        env.step(np.zeros(2, np.float32))


def test_excavator_through_the_adapter_passes_check_env():
    from jaxprior.envs.excavator import EPISODE_LENGTH, ExcavatorEnv
    from jaxprior.envs.excavator.events import COUNTERS

    made = gymnasium.make("jaxprior.envs.gym_adapter:jaxprior/Excavator-v0", seed=0)
    env = made.unwrapped
    assert isinstance(env, JaxGymnasiumEnv) and isinstance(env.env, ExcavatorEnv)
    assert env.episode_length == EPISODE_LENGTH
    assert env.observation_space.shape == (19,) and env.action_space.shape == (4,)
    _check(env)
    obs, info = env.reset(seed=0)
    assert np.isfinite(obs).all()
    assert all(c in info and f"total_{c}" in info for c in COUNTERS)
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0, 0.0, 0.0], np.float32))
    assert obs[5] > 0  # the boom set-point moves the boom up
    assert -1.0 <= reward <= 1.0 and not terminated and not truncated
    assert info["engine_power_kw"] > 0 and info["score"] == 0.0
