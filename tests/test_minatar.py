"""JAX-native pixel games for DART (jaxprior/envs/minatar.py, jaxprior/dart/jax_env.py) and the minatar presets.

Cheap (about 1 min on 2 cores, most of it compiling the four MinAtar step functions): every game through the
Env protocol under the project's gymnasium 1.4.0, PixelCatch's rules, the batched adapter's auto-reset and
episode returns, and the presets' configs and parameter counts (their docstrings quote them).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core import env as envlib
from jaxprior.core.config import ConfigError
from jaxprior.dart import jax_env
from jaxprior.envs import minatar

MINATAR = [g for g in minatar.GAMES if g != "PixelCatch"]
ACTIONS = {"MinAtar-Breakout": 3, "MinAtar-Asterix": 5, "MinAtar-Freeway": 3, "MinAtar-SpaceInvaders": 4}
CHANNELS = {"MinAtar-Breakout": 4, "MinAtar-Asterix": 4, "MinAtar-Freeway": 7, "MinAtar-SpaceInvaders": 6}


@pytest.mark.parametrize("game", MINATAR)
def test_minatar_game_through_the_env_protocol(game):
    import gymnasium

    assert gymnasium.__version__ == "1.4.0"  # gymnax runs under the project's gymnasium (requirements-jaxenvs.txt)
    env = minatar.make(game)
    assert env.frame_shape == (10, 10, CHANNELS[game]) and env.action_size == ACTIONS[game] and env.discrete
    assert env.observation_size == 100 * CHANNELS[game]

    @jax.jit
    def run(key):
        vs = envlib.vec_reset(env, key, 4)

        def body(vs, k):
            a = jax.random.randint(k, (4,), 0, env.action_size)
            vs, out = envlib.vec_step(env, vs, a, episode_length=minatar.episode_length(game))
            return vs, (vs.obs, out.reward, out.done)

        return jax.lax.scan(body, vs, jax.random.split(key, 200))

    vs, (obs, reward, done) = run(jax.random.PRNGKey(0))
    obs = np.asarray(obs)
    assert obs.shape == (200, 4, env.observation_size)
    assert set(np.unique(obs)) <= {0.0, 1.0} and obs.sum() > 0
    assert np.isfinite(np.asarray(reward)).all()
    # the frames change as the game runs (objects move)
    assert (np.abs(np.diff(obs, axis=0)).sum(axis=(1, 2)) > 0).mean() > 0.5
    frames = np.asarray(minatar.frame_uint8(jnp.asarray(obs[0]), env.frame_shape))
    assert frames.dtype == np.uint8 and frames.shape == (4, 10, 10, CHANNELS[game]) and set(np.unique(frames)) <= {0, 255}


def test_sticky_actions_repeat_the_previous_action():
    env0 = minatar.MinAtarEnv("MinAtar-Breakout", sticky_actions=0.0)
    env9 = minatar.MinAtarEnv("MinAtar-Breakout", sticky_actions=0.9)

    def last_actions(env):
        def body(s, a):
            s = env.step(s, a)
            return s, s.inner.last_action

        _, seen = jax.jit(lambda s: jax.lax.scan(body, s, jnp.asarray([1, 2, 1, 2, 1, 2, 1, 2])))(
            env.reset(jax.random.PRNGKey(1)))
        return [int(a) for a in seen]

    assert last_actions(env0) == [1, 2, 1, 2, 1, 2, 1, 2]
    assert last_actions(env9) != [1, 2, 1, 2, 1, 2, 1, 2]  # most steps repeat the one before
    with pytest.raises(ValueError, match="sticky_actions"):
        minatar.MinAtarEnv("MinAtar-Breakout", sticky_actions=1.0)
    with pytest.raises(ValueError, match="expected one of"):
        minatar.MinAtarEnv("Pong")


def test_pixel_catch_rules():
    env = minatar.PixelCatch()
    step = jax.jit(env.step)

    def play(key, policy):
        s = env.reset(key)
        total, n = 0.0, 0
        while not bool(s.terminated):
            f = np.asarray(s.obs).reshape(env.frame_shape)
            s = step(s, jnp.asarray(policy(f)))
            total += float(s.reward)
            n += 1
        return total, n

    def catcher(f):  # move the paddle (channel 1, bottom row) under the ball (channel 0)
        ball = int(np.argwhere(f[..., 0])[0][1])
        paddle = int(np.argmax(f[7, :, 1]))
        return 1 + int(np.sign(ball - paddle))

    for i in range(5):
        assert play(jax.random.PRNGKey(i), catcher) == (1.0, 7)
    assert play(jax.random.PRNGKey(7), lambda f: 1)[1] == 7
    scores = np.asarray(jax_env.random_returns(env, 512, 8, jax.random.PRNGKey(0)))
    assert set(np.unique(scores)) <= {-1.0, 1.0}
    assert -0.9 < scores.mean() < -0.4  # a uniform-random policy mostly misses


def test_jax_pixel_batch_auto_reset_and_returns():
    env = minatar.PixelCatch()
    batch = jax_env.JaxPixelBatch(env, 3, 8, seed=2)
    st = batch.reset(jax.random.PRNGKey(0))
    assert st.obs.shape == (3, 8, 8, 2) and st.obs.dtype == jnp.uint8
    step = jax.jit(batch.step)
    rewards = []
    for t in range(7):
        st = step(st, jnp.ones((3,), jnp.int32))
        rewards.append(np.asarray(st.reward))
        assert bool(st.terminated.all()) == (t == 6) and not bool(st.truncated.any())
    np.testing.assert_array_equal(np.asarray(st.info["episode_return"]), rewards[-1])
    assert np.asarray(st.obs)[:, 0, :, 0].sum() == 3 * 255  # the next episode's first frame: the ball on row 0
    # a time limit shorter than the episode truncates
    short = jax_env.JaxPixelBatch(env, 2, 4)
    st = short.reset(jax.random.PRNGKey(0))
    for t in range(4):
        st = short.step(st, jnp.ones((2,), jnp.int32))
    assert bool(st.truncated.all()) and not bool(st.terminated.any())


def test_minatar_presets_resolve_for_every_game():
    from experiments import dart as presets
    from jaxprior.dart import agent as agent_mod

    for game in minatar.GAMES:
        cfg = dataclasses.replace(presets.minatar(), game=game)
        r = cfg.resolved(3)
        h, _, c = agent_mod.frame_shape(game)
        assert (r.tokenizer.image_size, r.tokenizer.channels) == (h, c)
        assert r.world_model.tokens_per_frame == r.policy.tokens_per_obs == (16 if game == "PixelCatch" else 25)
        assert r.jax_native and r.episode_length() == minatar.episode_length(game)
    with pytest.raises(ConfigError, match="perceptual_weight=0"):
        dataclasses.replace(presets.minatar(), tokenizer=presets.tokenizer_minatar(perceptual_weight=1.0))
    with pytest.raises(ConfigError, match="num_down"):
        dataclasses.replace(presets.minatar(), tokenizer=presets.tokenizer_minatar(
            image_size=64, num_down=2, channel_mult=(1, 1, 1)))


def test_minatar_preset_parameter_counts():
    """The counts the ``minatar`` preset's docstring quotes (MinAtar-Breakout, 3 actions)."""
    from experiments import dart as presets
    from jaxprior.dart import world_model as wm
    from jaxprior.dart.policy import DartPolicy
    from jaxprior.dart.tokenizer import Tokenizer, param_count

    cfg = dataclasses.replace(presets.minatar(), game="MinAtar-Breakout").resolved(3)
    tok = jax.eval_shape(Tokenizer(cfg.tokenizer).init_train, jax.random.PRNGKey(0))
    wms = jax.eval_shape(lambda k: wm.create_train_state(k, cfg.world_model), jax.random.PRNGKey(0))
    pol = jax.eval_shape(lambda k: DartPolicy(cfg.policy).init_train_state(k), jax.random.PRNGKey(0))
    counts = (param_count(tok.params) + param_count(tok.codebook.codes), param_count(wms.params),
              param_count(pol.params))
    assert counts == PRESET_COUNTS, counts


#: Parameter counts of the minatar preset on Breakout (tokenizer incl. codebook, world model, policy).
PRESET_COUNTS = (690_884, 691_909, 409_092)
