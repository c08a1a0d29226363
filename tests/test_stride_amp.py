"""AMP discriminator hook and the goal-conditioned humanoid task env (thesis §4.4.1.3, §4.5; Peng et al. 2021).

MJX compiles slowly on CPU, so the humanoid is compiled once (module fixture ``rollout``: reset + 80
steps of 4 worlds in one ``jit``); the discriminator and PPO tests use small MLPs and a toy env.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.config import ConfigError
from jaxprior.core.ppo import PPOConfig, StepData, make_train
from jaxprior.envs import humanoid
from jaxprior.core.env import EnvState
from jaxprior.stride.motion import amp_obs
from jaxprior.stride.motion import motions
from jaxprior.envs import rotations as rot
from jaxprior.stride import task_env
from jaxprior.stride.amp import AMPConfig, AMPHook
from jaxprior.stride.policy import StrideConfig

WORLDS = 4
STEPS = 80
#: Cheaper XLA CPU compiles (about a third less compile time for the MJX humanoid; runtime is irrelevant here).
FAST_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def _compile(fn, *args):
    return jax.jit(fn).lower(*args).compile(compiler_options=FAST_COMPILE)


@pytest.fixture(scope="module")
def walk_clip():
    return motions.generate("Walk", 1.0, humanoid.CONTROL_FPS)


@pytest.fixture(scope="module")
def sampler(walk_clip):
    return amp_obs.reference_sampler([walk_clip], n=2)


@pytest.fixture(scope="module")
def env(walk_clip):
    cfg = task_env.TaskEnvConfig(
        task="heading_aim", window_frames=2, amp_frames=2, reference_init_prob=0.5, termination_reward=-1.0
    )
    return task_env.HumanoidTaskEnv(cfg, [walk_clip])


@pytest.fixture(scope="module")
def rollout(env):
    """Reset 4 worlds and step them 80 times with zero torques (they fall), all in one jit (vmap inside)."""

    def run(key):
        first = jax.vmap(env.reset)(jax.random.split(key, WORLDS))

        def body(s, _):
            s = jax.vmap(env.step)(s, jnp.zeros((WORLDS, env.action_size)))
            out = dict(obs=s.obs, reward=s.reward, terminated=s.terminated, height=s.info["root_height"],
                       amp=s.info["amp_obs"], task_reward=s.info["task_reward"])
            return s, out

        _, traj = jax.lax.scan(body, first, None, length=STEPS)
        return first, traj

    key = jax.random.PRNGKey(0)
    first, traj = _compile(run, key)(key)  # key 0: worlds 0 and 3 reset from the clip
    return jax.device_get(first), jax.device_get(traj)


# ---------------------------------------------------------------------------------------------- env


def test_env_sizes_match_stride_policy(env):
    assert env.frame_size == 244 and env.action_size == 17 and env.goal_size == 5
    assert env.observation_size == 2 * 244 + 5
    assert StrideConfig(**env.stride_sizes()).observation_size == env.observation_size
    assert env.amp_observation_size == 2 * amp_obs.AMP_FEATURE_SIZE


def test_env_shapes_under_jit_vmap(env, rollout):
    first, traj = rollout
    assert first.obs.shape == (WORLDS, env.observation_size)
    assert traj["obs"].shape == (STEPS, WORLDS, env.observation_size)
    assert traj["amp"].shape == (STEPS, WORLDS, env.amp_observation_size)
    assert traj["reward"].shape == (STEPS, WORLDS) and traj["reward"].dtype == np.float32
    assert np.isfinite(traj["obs"]).all() and np.isfinite(traj["amp"]).all()
    # the proprioceptive window and the AMP window shift by one frame per step (oldest first)
    np.testing.assert_allclose(traj["obs"][1:, :, :244], traj["obs"][:-1, :, 244:488], atol=1e-6)
    f = amp_obs.AMP_FEATURE_SIZE
    np.testing.assert_allclose(traj["amp"][1:, :, :f], traj["amp"][:-1, :, f:], atol=1e-6)
    # after a reset the window repeats the reset frame
    np.testing.assert_allclose(first.obs[:, :244], first.obs[:, 244:488])


def test_goal_in_obs(env, rollout):
    first, _ = rollout
    goal = first.obs[:, -env.goal_size :]
    ts = first.inner
    heading = np.asarray(jax.vmap(rot.heading_angle)(jnp.asarray(ts.pipeline.qpos[:, 3:7])))
    target = np.arctan2(ts.target_dir[:, 1], ts.target_dir[:, 0])
    face = np.arctan2(ts.face_dir[:, 1], ts.face_dir[:, 0])
    np.testing.assert_allclose(goal[:, 0], np.cos(target - heading), atol=1e-5)
    np.testing.assert_allclose(goal[:, 1], np.sin(target - heading), atol=1e-5)
    np.testing.assert_allclose(goal[:, 2], ts.target_speed, atol=1e-6)
    np.testing.assert_allclose(goal[:, 3], np.cos(face - heading), atol=1e-5)
    np.testing.assert_allclose(goal[:, 4], np.sin(face - heading), atol=1e-5)
    lo, hi = env.config.speed_range
    assert np.all((ts.target_speed >= lo) & (ts.target_speed <= hi))
    assert len(np.unique(np.round(target, 4))) == WORLDS  # goals differ between worlds


def test_fall_terminates_with_termination_reward(env, rollout):
    _, traj = rollout
    below = traj["height"] < env.config.fall_height
    term = traj["terminated"] > 0
    np.testing.assert_array_equal(term, below)
    assert term.any(axis=0).all(), "every unactuated humanoid should fall within 80 steps"
    np.testing.assert_allclose(traj["reward"][term], env.config.termination_reward)
    alive = ~term
    np.testing.assert_allclose(traj["reward"][alive], traj["task_reward"][alive])
    assert np.all((traj["task_reward"] >= 0) & (traj["task_reward"] <= 1))


def test_reference_state_init(env, rollout, walk_clip):
    first, _ = rollout
    qpos = first.inner.pipeline.qpos
    ref_feat = np.asarray(env.reference.features)
    feat = first.info["amp_features"]
    from_ref = np.min(np.abs(feat[:, None, :] - ref_feat[None]).max(-1), axis=1) < 1e-3
    default = np.abs(qpos - np.asarray(env.brax_env.sys.init_q)).max(-1) <= env.config.reset_noise + 1e-6
    assert np.all(from_ref ^ default), (from_ref, default)
    assert from_ref.any() and default.any()
    np.testing.assert_allclose(qpos[from_ref, :2], 0.0, atol=1e-6)  # moved to the origin
    # the older AMP frame of a reference reset is the clip's previous frame, not a copy of the current one
    f = amp_obs.AMP_FEATURE_SIZE
    w = first.info["amp_obs"][from_ref]
    assert np.abs(w[:, :f] - w[:, f:]).max() > 1e-3


def test_task_rewards_follow_amp_forms():
    heading = task_env.HumanoidTaskEnv(task_env.TaskEnvConfig(task="heading"))
    location = task_env.HumanoidTaskEnv(task_env.TaskEnvConfig(task="location_aim", facing_weight=0.0))

    class P:  # only qpos is read by the reward
        qpos = jnp.asarray(heading._init_q)

    ts = task_env.TaskState(pipeline=None, window=None, amp_window=None, target_dir=jnp.array([1.0, 0.0]),
                     target_speed=jnp.asarray(1.5), target_pos=jnp.array([3.0, 4.0]),
                     face_dir=jnp.array([1.0, 0.0]), steps=None, key=None)
    r_match = heading._task_reward(ts, P, jnp.array([1.5, 0.0]))
    r_back = heading._task_reward(ts, P, jnp.array([-1.5, 0.0]))
    np.testing.assert_allclose(r_match, 1.0, atol=1e-6)
    np.testing.assert_allclose(r_back, math.exp(-0.25 * 9.0), rtol=1e-5)
    # location: 5 m away, moving straight at the target at v* -> only the position term is below 1
    r_far = location._task_reward(ts, P, jnp.array([0.9, 1.2]))
    np.testing.assert_allclose(r_far, 0.7 * math.exp(-0.5 * 25.0) + 0.3, rtol=1e-5)
    at_target = ts.replace(target_pos=jnp.array([0.0, 0.0]))
    np.testing.assert_allclose(location._task_reward(at_target, P, jnp.zeros(2)), 1.0, atol=1e-6)


# ---------------------------------------------------------------------------------------------- AMP


def _agent_like(windows, key, scale):
    """Windows clearly unlike the reference: reference rows plus large Gaussian noise (in std units)."""
    std = jnp.std(windows, axis=0) + 0.05
    return windows + scale * std * jax.random.normal(key, windows.shape)


def _train(hook, sampler, fresh, iterations, key):
    state = jax.jit(hook.init)(key)
    step = StepData(obs=None, action=None, next_obs=None, reward=None, terminated=None, done=None,
                    info={"amp_obs": fresh})
    keys = jax.random.split(jax.random.fold_in(key, 1), iterations)
    update = _compile(hook.update, state, step, keys[0])
    metrics = None
    for k in keys:
        state, metrics = update(state, step, k)
    return state, metrics


@pytest.fixture(scope="module")
def trained(sampler):
    cfg = AMPConfig(hidden=(64, 64), learning_rate=1e-3, batch_size=128, disc_steps=8, buffer_size=512,
                    gradient_penalty=0.0)
    ref = sampler.windows
    fresh = _agent_like(ref[jax.random.randint(jax.random.PRNGKey(0), (128,), 0, ref.shape[0])],
                        jax.random.PRNGKey(1), 3.0).reshape(4, 32, -1)
    out = {}
    for gp in (0.0, 10.0):
        hook = AMPHook(sampler, dataclasses.replace(cfg, gradient_penalty=gp))
        out[gp] = (hook, *_train(hook, sampler, fresh, 15, jax.random.PRNGKey(2)))
    return out, fresh.reshape(-1, fresh.shape[-1])


def test_discriminator_separates_reference_from_agent(trained, sampler):
    out, fresh = trained
    hook, state, metrics = out[10.0]
    test_agent = _agent_like(sampler.windows, jax.random.PRNGKey(7), 3.0)  # unseen noisy windows
    x = jnp.concatenate([sampler.windows, test_agent, sampler.windows * 0 + 1e3])
    n = sampler.windows.shape[0]
    logits, prob, reward = jax.device_get(
        jax.jit(lambda s, x: (hook.logits(s, x), hook.probability(s, x), hook.style_reward(s, x)))(state, x)
    )
    p_ref, p_agent = prob[:n].mean(), prob[n : 2 * n].mean()
    assert p_ref > p_agent + 0.3, (p_ref, p_agent)
    assert reward[:n].mean() > reward[n : 2 * n].mean() + 0.3
    assert float(metrics["accuracy"]) > 0.8
    # BCE reward is -log(1 - D), clipped at -log(min_prob)
    expected = np.minimum(-np.log1p(-1.0 / (1.0 + np.exp(-logits.astype(np.float64)))), -math.log(1e-4))
    np.testing.assert_allclose(reward[: 2 * n], expected[: 2 * n], rtol=2e-3, atol=2e-3)
    assert reward[2 * n :].max() <= -math.log(1e-4) + 1e-5


def test_gradient_penalty_nonnegative_and_reduces_input_gradient(trained, sampler):
    out, _ = trained
    g = {}
    ref = sampler.windows
    agent = _agent_like(ref, jax.random.PRNGKey(11), 3.0)  # unlike ref: its rows must not enter the penalty

    def reference_loss(params, s):  # the textbook form: separate passes and a vmap of per-sample input grads
        z_ref, z_agent = (ref - s.mean) / s.std, (agent - s.mean) / s.std
        apply = lambda z: hook.net.apply(params, z)  # noqa: E731
        per = jax.vmap(jax.grad(lambda zi: apply(zi)))(z_ref)
        data = jnp.mean(jax.nn.softplus(-apply(z_ref))) + jnp.mean(jax.nn.softplus(apply(z_agent)))
        return data + 0.5 * hook.config.gradient_penalty * jnp.mean(jnp.sum(per**2, axis=-1))

    for gp, (hook, state, metrics) in out.items():
        assert float(metrics["grad_penalty"]) >= 0.0
        norms, penalty = jax.jit(lambda s: (hook.input_gradient_norm(s, ref), hook.loss(s.params, s, ref, agent)[1]))(state)
        g[gp] = float(jnp.mean(norms))
        # the penalty term of the loss is E_ref ||∇ l||^2 of the same gradients
        np.testing.assert_allclose(penalty["grad_penalty"], jnp.mean(norms**2), rtol=1e-4)
        # and the loss (value and parameter gradient) is the textbook one
        (v, _), grads = jax.jit(jax.value_and_grad(lambda p, s: hook.loss(p, s, ref, agent), has_aux=True))(
            state.params, state)
        v_ref, grads_ref = jax.jit(jax.value_and_grad(reference_loss))(state.params, state)
        np.testing.assert_allclose(v, v_ref, rtol=1e-5)
        for a, b in zip(jax.tree.leaves(grads), jax.tree.leaves(grads_ref)):
            np.testing.assert_allclose(a, b, rtol=2e-4, atol=1e-6)
    assert g[10.0] < 0.7 * g[0.0], g


def test_replay_ring_fills_and_wraps(trained):
    out, fresh = trained
    hook, state, _ = out[0.0]
    # 15 updates x 128 fresh rows into a 512-row ring: full, write position at 15*128 mod 512
    assert int(state.buffer_fill) == 512
    assert int(state.buffer_pos) == (15 * 128) % 512
    np.testing.assert_allclose(state.buffer[:128], fresh, atol=0)  # the ring holds the agent windows
    assert int(state.steps) == 15 * 8


def test_running_normalizer_pools_agent_and_reference(sampler):
    cfg = AMPConfig(hidden=(16,), batch_size=32, disc_steps=1, buffer_size=64, normalizer="running")
    hook = AMPHook(sampler, cfg)
    ref = np.asarray(sampler.windows, np.float64)
    fresh = jnp.asarray(ref[:32] + 50.0)  # far from the reference on every feature
    state = jax.jit(hook.init)(jax.random.PRNGKey(0))
    # before any update: the reference statistics (the fixed normaliser's)
    np.testing.assert_allclose(state.mean, ref.mean(0), atol=1e-4)
    np.testing.assert_allclose(state.std, np.maximum(ref.std(0), cfg.norm_min_std), rtol=1e-3, atol=1e-5)
    step = StepData(obs=None, action=None, next_obs=None, reward=None, terminated=None, done=None,
                    info={"amp_obs": fresh})
    key = jax.random.PRNGKey(3)
    new, _ = jax.jit(hook.update)(state, step, key)
    drawn = np.asarray(sampler.sample(jax.random.split(key, 3)[2], 32), np.float64)
    pooled = np.concatenate([ref, np.asarray(fresh, np.float64), drawn])
    assert float(new.norm_stats.count) == pooled.shape[0]
    np.testing.assert_allclose(new.mean, pooled.mean(0), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(new.std, np.maximum(pooled.std(0), cfg.norm_min_std), rtol=1e-3, atol=1e-3)
    assert float(jnp.min(new.std - state.std)) > 1.0  # the scale now covers where the agent is
    # the fixed normaliser never moves
    fixed = AMPHook(sampler, dataclasses.replace(cfg, normalizer="reference"))
    s0 = jax.jit(fixed.init)(jax.random.PRNGKey(0))
    s1, _ = jax.jit(fixed.update)(s0, step, key)
    np.testing.assert_array_equal(s0.mean, s1.mean)
    np.testing.assert_array_equal(s0.std, s1.std)


class StyleEnv:
    """2-D toy whose AMP window is [previous action, action]; task reward 1 - |x|."""

    observation_size = 2
    action_size = 2
    discrete = False
    amp_observation_size = 4

    def reset(self, key):
        x = jax.random.uniform(key, (2,), minval=-0.5, maxval=0.5)
        return EnvState(inner=(x, jnp.zeros(2)), obs=x, reward=jnp.zeros(()), terminated=jnp.zeros(()),
                        info={"amp_obs": jnp.zeros(4)})

    def step(self, state, action):
        x, prev = state.inner
        a = jnp.clip(action, -1.0, 1.0)
        x = x + 0.1 * a
        return EnvState(inner=(x, a), obs=x, reward=1.0 - jnp.mean(jnp.abs(x)), terminated=jnp.zeros(()),
                        info={"amp_obs": jnp.concatenate([prev, a])})


def test_hook_inside_compiled_ppo():
    windows = 0.5 + 0.05 * jax.random.normal(jax.random.PRNGKey(0), (256, 4))
    ref = amp_obs.ReferenceSampler(windows=windows, clip_start=jnp.array([0], jnp.int32),
                                   clip_count=jnp.array([256], jnp.int32), n=2, names=("toy",))
    cfg = AMPConfig(hidden=(16,), batch_size=32, disc_steps=2, buffer_size=128, task_weight=0.3, style_weight=0.7)
    hook = AMPHook(ref, cfg)
    ppo = make_train(PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=1,
                               policy_hidden=(16,), value_hidden=(16,), updates_per_chunk=3), StyleEnv(), [hook])
    state0 = jax.jit(ppo.init)(jax.random.PRNGKey(1))
    update = _compile(ppo.update, state0)  # the same pure iteration ppo.chunk scans
    state, history = state0, []
    for _ in range(3):
        state, metrics = update(state)
        history.append(metrics)
    m = {k: np.stack([np.asarray(h[k]) for h in history]) for k in history[0]}
    for k in ("amp/style_reward", "amp/disc_loss", "amp/grad_penalty", "amp/prob_ref", "amp/buffer_fill"):
        assert m[k].shape == (3,) and np.isfinite(np.asarray(m[k])).all(), k
    assert np.all(np.asarray(m["amp/style_reward"]) > 0)
    # the learner's reward is w_task r_task + w_style r_style
    np.testing.assert_allclose(m["reward"], 0.3 * m["amp/task_reward"] + 0.7 * m["amp/style_reward"], rtol=1e-4)
    np.testing.assert_array_equal(np.asarray(m["amp/buffer_fill"]), [64, 128, 128])
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), state.hook_states[0].params,
                         state0.hook_states[0].params)
    assert max(jax.tree.leaves(moved)) > 0


# ---------------------------------------------------------------------------------------------- errors


def test_bad_configs_rejected(sampler):
    with pytest.raises(ConfigError, match="loss"):
        AMPConfig(loss="wgan")
    with pytest.raises(ConfigError, match="replay_fraction"):
        AMPConfig(replay_fraction=1.5)
    with pytest.raises(ConfigError, match="task"):
        task_env.TaskEnvConfig(task="dance")
    with pytest.raises(ConfigError, match="speed_range"):
        task_env.TaskEnvConfig(speed_range=(2.0, 1.0))
    with pytest.raises(ValueError, match="reference clips"):
        task_env.HumanoidTaskEnv(task_env.TaskEnvConfig(reference_init_prob=0.5))
    hook = AMPHook(sampler, AMPConfig(hidden=(8,)))
    with pytest.raises(ValueError, match="amp_frames"):
        hook.init(jax.random.PRNGKey(0), StyleEnv())
    state = hook.init(jax.random.PRNGKey(0))
    with pytest.raises(KeyError, match="amp_obs"):
        hook.reward(state, (), StepData(None, None, None, jnp.zeros(2), None, None, {"distance": jnp.zeros(2)}))
    with pytest.raises(ValueError, match="last dim 124"):
        hook.logits(state, jnp.zeros((3, 10)))
