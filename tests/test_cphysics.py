"""MuJoCo's C engine (``physics=mujoco``, jaxprior/envs/cphysics.py) against MJX and against itself.

Cost on the 2-core machine (idle): the MJX comparison ~60-90 s (one MJX compile of a 120-step scan), the rest
a few seconds each.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from jaxprior.envs import cphysics
from jaxprior.envs.excavator import ExcavatorConfig, ExcavatorEnv

STEPS = 120


def _arm_actions():
    """A contact-free arm motion: swing left, boom up, stick out, then back, bucket open and closed."""
    a = np.zeros((STEPS, 4), np.float32)
    a[:40] = [0.5, 0.4, 0.3, 0.2]
    a[40:80] = [-0.3, 0.0, 0.4, -0.3]
    a[80:] = [0.2, -0.3, -0.2, 0.4]
    return jnp.asarray(a)


def _rollout(env, actions):
    def roll(key):
        s = env.reset(key)

        def f(s, a):
            s = env.step(s, a)
            return s, (s.obs, s.info["total_equipment_collisions"], s.info["total_environment_collisions"],
                       s.info["total_bucket_self_contact"], s.reward)

        return jax.lax.scan(f, s, actions)

    return jax.jit(roll)(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def c_env():
    return ExcavatorEnv(ExcavatorConfig(physics="mujoco"))


def test_engines_agree_on_a_contact_free_arm_trajectory(c_env):
    """Same start, same controls, 120 steps (2 s at 60 Hz), no contact in either engine (float64 C against
    float32 MJX, same MJCF and servo law): boom, stick and bucket within 5e-4 rad, the swing within 5e-3 rad
    (measured 2.5e-3: a constant 0.0028 rad/s gap while the house accelerates in the first 40 steps, 0.5 % of
    its speed, then no further growth), the bucket-goal distance within 3 cm (measured 1.0 cm)."""
    acts = _arm_actions()
    _, (obs_c, eq_c, env_c, self_c, _) = _rollout(c_env, acts)
    _, (obs_m, eq_m, env_m, self_m, _) = _rollout(ExcavatorEnv(ExcavatorConfig(physics="mjx")), acts)
    obs_c, obs_m = np.asarray(obs_c), np.asarray(obs_m)
    assert np.all(np.isfinite(obs_c)) and np.all(np.isfinite(obs_m))
    assert float(np.max(eq_c)) == float(np.max(eq_m)) == 0.0
    assert float(np.max(env_c)) == float(np.max(env_m)) == 0.0
    assert float(np.max(self_c)) == float(np.max(self_m)) == 0.0
    moved = np.abs(obs_c[-1, :4] - obs_c[0, :4])
    assert moved.max() > 0.3  # the arm really moved
    dq = np.abs(obs_c[:, :4] - obs_m[:, :4]).max(axis=0)
    assert dq[0] < 5e-3 and dq[1:].max() < 5e-4, dq
    d0 = c_env.start_goal_distance
    dd = np.abs(obs_c[:, 17] - obs_m[:, 17]).max() * d0
    assert dd < 3e-2, dd  # measured 1.0 cm: the swing gap at the bucket's reach


def test_c_engine_is_bit_identical_across_a_split_and_thread_counts(c_env, monkeypatch):
    """10 steps of 3 worlds at once equal 4 + 6 steps with the state round-tripped through NumPy (a checkpoint),
    and a 1-thread pool gives the same bits as the default pool."""
    acts = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (10, 3, 4)).astype(np.float32))
    step = jax.jit(jax.vmap(c_env.step))
    s0 = jax.jit(jax.vmap(c_env.reset))(jax.random.split(jax.random.PRNGKey(3), 3))

    def run(s, a):
        for t in range(a.shape[0]):
            s = step(s, a[t])
        return s

    full = run(s0, acts)
    half = run(s0, acts[:4])
    half = jax.tree.map(lambda x: jnp.asarray(np.array(x)), half)
    split = run(half, acts[4:])
    one = ExcavatorEnv(ExcavatorConfig(physics="mujoco"))
    one.worlds = cphysics.Worlds(one.mj_model, nthread=1)
    single = jax.jit(jax.vmap(one.step))
    s1 = s0
    for t in range(acts.shape[0]):
        s1 = single(s1, acts[t])
    for other in (split, s1):
        for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(other)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_physics_choice_and_refusals(monkeypatch, capsys):
    monkeypatch.delenv("JAXPRIOR_PHYSICS", raising=False)
    assert cphysics.resolve("auto") == "mujoco"  # the test machine's backend is the CPU
    monkeypatch.setenv("JAXPRIOR_PHYSICS", "mjx")
    assert cphysics.resolve("auto") == "mjx"
    assert cphysics.resolve("mujoco") == "mujoco"  # an explicit choice beats the variable
    with pytest.raises(ValueError, match="physics must be one of auto, mjx, mujoco"):
        cphysics.resolve("bullet")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    with pytest.raises(ValueError, match="physics=mujoco steps the worlds on the host CPU, but JAX's default device is gpu"):
        cphysics.resolve("mujoco")
    monkeypatch.delenv("JAXPRIOR_PHYSICS")
    assert cphysics.resolve("auto") == "mjx"


def test_frames_kernel_equals_a_plain_mj_step_loop():
    """The humanoid's kernel (5 mj_step per control, Brax's model) gives exactly what a Python loop over C
    mj_step gives from the same state and controls (float32 controls, float64 state)."""
    from jaxprior.stride.task_env import HumanoidTaskEnv, TaskEnvConfig

    env = HumanoidTaskEnv(TaskEnvConfig(physics="mujoco"))
    m = env.worlds.model
    rng = np.random.default_rng(0)
    ctrls = rng.uniform(-0.4, 0.4, (6, m.nu)).astype(np.float32)
    d = mujoco.MjData(m)
    d.qpos[:] = env._init_q
    mujoco.mj_forward(m, d)
    data = jax.tree.map(jnp.asarray, env.worlds.data(d))
    step = jax.jit(lambda dd, u: cphysics.frames_step(env.worlds, dd, u, env._n_frames, ("xpos",)))
    for u in ctrls:
        data, fields, failed = step(data, jnp.asarray(u))
        d.ctrl[:] = u
        for _ in range(env._n_frames):
            mujoco.mj_step(m, d)
        assert float(failed) == 0.0
    np.testing.assert_array_equal(np.asarray(data.qpos), d.qpos.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(data.raw).view(np.float64)[1:1 + m.nq], d.qpos)
    np.testing.assert_array_equal(np.asarray(fields["xpos"]), d.xpos.astype(np.float32))


def test_a_reward_run_resumes_only_under_its_engine(tmp_path):
    """A chapter-2 run directory records the engine it resolved; a resume under the other is refused in one line
    naming both (a directory from before the C engine, with no ``physics`` key, counts as MJX)."""
    import dataclasses
    import json

    from jaxprior.core.driver import RunDirError
    from jaxprior.reward.experiment import RUN_CONFIG, RewardExperimentConfig, open_experiment

    cfg = RewardExperimentConfig(physics="mjx")
    open_experiment(tmp_path, cfg, resume=False)
    with pytest.raises(RunDirError) as err:
        open_experiment(tmp_path, dataclasses.replace(cfg, physics="mujoco"), resume=True)
    msg = str(err.value)
    assert "\n" not in msg and "physics=mjx" in msg and "physics=mujoco" in msg
    open_experiment(tmp_path, cfg, resume=True)  # the same engine resumes
    saved = json.loads((tmp_path / RUN_CONFIG).read_text())
    del saved["physics"]  # a run directory written before the C engine
    (tmp_path / RUN_CONFIG).write_text(json.dumps(saved))
    with pytest.raises(RunDirError, match="it ran on physics=mjx, this call would run on physics=mujoco"):
        open_experiment(tmp_path, dataclasses.replace(cfg, physics="mujoco"), resume=True)
