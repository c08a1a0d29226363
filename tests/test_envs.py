import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.env import EnvState, vec_reset, vec_step
from jaxprior.envs.toy import PointEnv


class CountEnv:
    """obs = [steps so far]; terminates when the action is 1; reward 1 per step."""

    observation_size = 1
    action_size = 2
    discrete = True

    def reset(self, key):
        return EnvState(inner=jnp.zeros(()), obs=jnp.zeros((1,)), reward=jnp.zeros(()), terminated=jnp.zeros(()))

    def step(self, state, action):
        t = state.inner + 1
        return EnvState(inner=t, obs=t[None], reward=jnp.ones(()), terminated=(action == 1).astype(jnp.float32))


def test_time_limit_truncates_and_resets_keeping_final_obs():
    env = CountEnv()
    vs = vec_reset(env, jax.random.PRNGKey(0), 3)
    step = jax.jit(lambda vs, a: vec_step(env, vs, a, episode_length=4))
    outs = []
    for _ in range(5):
        vs, out = step(vs, jnp.zeros((3,), jnp.int32))
        outs.append(out)
    # step 4 hits the limit: truncated, not terminated; final obs is the pre-reset one (4), obs reset to 0
    assert [float(o.truncated[0]) for o in outs] == [0, 0, 0, 1, 0]
    assert all(float(o.terminated[0]) == 0 for o in outs)
    assert float(outs[3].final_obs[0, 0]) == 4.0
    assert float(outs[4].final_obs[0, 0]) == 1.0  # the new episode's first step
    np.testing.assert_array_equal(np.asarray(vs.last_return), [4.0, 4.0, 4.0])
    np.testing.assert_array_equal(np.asarray(vs.last_length), [4, 4, 4])


def test_termination_is_not_truncation_and_resets_only_that_world():
    env = CountEnv()
    vs = vec_reset(env, jax.random.PRNGKey(0), 2)
    vs, _ = vec_step(env, vs, jnp.array([0, 0]), episode_length=10)
    vs, out = vec_step(env, vs, jnp.array([1, 0]), episode_length=10)
    np.testing.assert_array_equal(np.asarray(out.terminated), [1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(out.truncated), [0.0, 0.0])
    np.testing.assert_array_equal(np.asarray(out.done), [1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(vs.obs[:, 0]), [0.0, 2.0])  # world 0 was reset
    np.testing.assert_array_equal(np.asarray(vs.steps), [0, 2])
    assert float(vs.last_return[0]) == 2.0 and float(vs.last_return[1]) == 0.0


def test_resets_draw_fresh_random_starts():
    env = PointEnv()
    vs = vec_reset(env, jax.random.PRNGKey(1), 4)
    starts = [np.asarray(vs.obs[:, 0])]
    for _ in range(3):
        for _ in range(2):
            vs, _ = vec_step(env, vs, jnp.zeros((4, 1)), episode_length=2)
        starts.append(np.asarray(vs.obs[:, 0]))
    starts = np.stack(starts)
    assert len(np.unique(np.round(starts, 6))) == starts.size  # no start state repeats


def test_vec_step_rejects_wrong_batch():
    env = PointEnv()
    vs = vec_reset(env, jax.random.PRNGKey(0), 4)
    with pytest.raises(ValueError, match="leading dim num_envs=4"):
        vec_step(env, vs, jnp.zeros((3, 1)), episode_length=5)


def test_brax_adapter_steps_inverted_pendulum():
    from jaxprior.envs.brax_envs import BraxEnv

    env = BraxEnv("inverted_pendulum")
    assert (env.observation_size, env.action_size, env.discrete) == (4, 1, False)
    vs = jax.jit(lambda key: vec_reset(env, key, 2))(jax.random.PRNGKey(0))  # run eagerly, ~280 ops compile one by one
    step = jax.jit(lambda vs, a: vec_step(env, vs, a, episode_length=1000))
    obs0 = np.asarray(vs.obs)
    for _ in range(3):
        vs, out = step(vs, jnp.ones((2, 1)))
    assert np.all(np.asarray(out.reward) == 1.0)
    assert not np.allclose(np.asarray(vs.obs), obs0)  # the cart moved
    with pytest.raises(ValueError, match="unknown Brax environment 'nope'"):
        BraxEnv("nope")


def test_mjx_and_brax_import_without_the_warp_notices():
    """mujoco prints two "Failed to import warp" lines on a machine without Warp; our imports drop exactly those."""
    import importlib.util
    import subprocess
    import sys

    # first every module that reaches MuJoCo or Brax at import time (the humanoid reads brax's asset path)
    code = ("import jaxprior.envs.humanoid, jaxprior.stride.task_env, jaxprior.stride.curriculum, "
            "jaxprior.envs.excavator.env, jaxprior.reward.experiment, jaxprior.cli\n"
            "from jaxprior.envs.quiet_imports import quiet_import\n"
            "quiet_import('brax.envs'); print('other output stays')\n"
            "import mujoco.mjx\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "other output stays\n", out.stdout
    if importlib.util.find_spec("warp") is None:  # the premise: without Warp, a plain import does print them
        plain = subprocess.run([sys.executable, "-c", "import mujoco.mjx"], capture_output=True, text=True, timeout=300)
        assert "Failed to import warp" in plain.stdout
