"""Tests for the two decode options of jaxprior.dart.world_model (``WorldModelConfig.decode``).

* ``sequential`` (the thesis): pinned to the values the code gave before the option existed.
* ``parallel`` (parallel observation prediction, Cohen et al. 2024): the training mask is exactly what
  :func:`~jaxprior.dart.world_model.parallel_training_layout` claims, the imagination's logits equal a full
  masked forward pass, a few updates lower the loss, a bad value is one line.

Toy process as in tests/test_dart_world_model.py: a marker at p in [0, 6) moved left/stay/right; a frame is
the K = 4 tokens [p, 6 + p, 12 + p % 2, 15].
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import experiments
from experiments import dart as dart_presets
from jaxprior.core.config import ConfigError, override
from jaxprior.dart import world_model as wm
from jaxprior.dart import imagination

P, A = 6, 3
SEQ = dart_presets.world_model_tiny(A, num_layers=1)  # one layer: the pinned rollout compiles faster
PAR = dart_presets.world_model_tiny(A, decode="parallel")
K, T = PAR.tokens_per_frame, PAR.context_steps
TRAIN_STEPS, BATCH = 40, 32  # token loss at 40 updates: 0.39x its first value (the test asks < 0.6x)


def _episodes(rng, n):
    p = rng.integers(0, P, size=n)
    pos, actions = np.zeros((n, T), np.int64), rng.integers(0, A, size=(n, T))
    for t in range(T):
        pos[:, t] = p
        p = np.clip(p + actions[:, t] - 1, 0, P - 1)
    tokens = np.stack([pos, P + pos, 2 * P + pos % 2, np.full_like(pos, 15)], axis=-1).astype(np.int32)
    rewards = np.where(np.clip(pos + actions - 1, 0, P - 1) == P - 1, 1.0, 0.0).astype(np.float32)
    return dict(tokens=tokens, actions=actions.astype(np.int32), rewards=rewards, dones=rewards > 0,
                mask=np.ones((n, T), bool))


def _policy(carry, tokens, key):
    return (tokens[:, 0] + carry) % A, carry + 1, {}


@pytest.fixture(scope="module")
def trained():
    """The parallel model after TRAIN_STEPS updates: (params, first metrics, last metrics)."""
    rng = np.random.default_rng(0)
    data = _episodes(rng, 2048)
    state = wm.create_train_state(jax.random.key(0), PAR)
    first = None
    for i in range(TRAIN_STEPS):
        idx = rng.integers(0, len(data["tokens"]), size=BATCH)
        state, metrics = wm.train_step(state, {k: jnp.asarray(v[idx]) for k, v in data.items()}, jax.random.key(i))
        if i == 0:
            first = {k: float(v) for k, v in metrics.items()}
    return state.params, first, {k: float(v) for k, v in metrics.items()}


@pytest.fixture(scope="module")
def batch():
    d = _episodes(np.random.default_rng(5), 4)
    return jnp.asarray(d["tokens"]), jnp.asarray(d["actions"])


# ---------------------------------------------------------------- sequential: unchanged


def test_sequential_imagination_is_pinned():
    """Values of ``imagine`` (decode='sequential', the default) as computed before the decode option existed
    (same config, seed, context and policy; tests run at XLA's level 0, tests/conftest.py)."""
    assert SEQ.decode == "sequential" and wm.WorldModelConfig().decode == "sequential"
    assert dart_presets.paper().world_model.decode == dart_presets.cpu().world_model.decode == "sequential"
    params = wm.init(jax.random.key(7), SEQ)
    ctx = (jnp.arange(16, dtype=jnp.int32).reshape(2, 2, 4) * 5) % 16
    roll = imagination.imagine(params, _policy, jnp.zeros((), jnp.int32), ctx, jnp.asarray([[1], [2]], jnp.int32), 3,
                      jax.random.key(3), 1.0, cfg=SEQ, reward_mode="sample", return_logits=True)
    assert np.asarray(roll.tokens).tolist() == [
        [[4, 9, 14, 3], [7, 6, 10, 9], [6, 9, 15, 9], [12, 4, 11, 0]],
        [[12, 1, 6, 11], [2, 10, 10, 2], [10, 7, 10, 3], [0, 13, 2, 10]]]
    assert np.asarray(roll.actions).tolist() == [[1, 2, 2], [0, 0, 0]]
    assert np.asarray(roll.dones).astype(int).tolist() == [[1, 0, 0], [0, 0, 1]]

    def sums(x):
        x = np.asarray(x, np.float64)
        return float(x.sum()), float((x * np.arange(x.size).reshape(x.shape) / x.size).sum())

    expected = {"rewards": (-1.0, -0.5), "done_probs": (3.0015682876110077, 1.2491705864667892),
                "reward_logits": (0.07692182518076152, 0.050479757159741394),
                "done_logits": (0.052326963865198195, 0.02193902237922885),
                "token_logits": (0.9776541830151473, 0.47597126339033236)}
    for name, want in expected.items():
        np.testing.assert_allclose(sums(getattr(roll, name)), want, rtol=0, atol=2e-6, err_msg=name)


# ---------------------------------------------------------------- parallel: the training mask


def test_parallel_training_layout_small_case():
    positions, mask = wm.parallel_training_layout(3, 2)     # 3 steps of [z^1, z^2, a]; blocks for z_2, z_3
    assert positions.tolist() == [0, 1, 2, 3, 4, 5, 6, 7, 8, 3, 4, 6, 7]
    assert mask.shape == (13, 13) and not mask[:9, 9:].any()          # real never sees a prediction input
    np.testing.assert_array_equal(mask[:9, :9], np.tril(np.ones((9, 9), bool)))
    np.testing.assert_array_equal(mask[9:11], np.array([[1] * 3 + [0] * 6 + [1, 0, 0, 0],
                                                        [1] * 3 + [0] * 6 + [1, 1, 0, 0]], bool))
    np.testing.assert_array_equal(mask[11:13], np.array([[1] * 6 + [0] * 3 + [0, 0, 1, 0],
                                                         [1] * 6 + [0] * 3 + [0, 0, 1, 1]], bool))


def test_parallel_block_sees_exactly_its_history(trained, batch):
    params, _, _ = trained
    tokens, actions = batch
    out = wm.forward(params, tokens, actions, cfg=PAR)
    np.testing.assert_array_equal(np.asarray(out.token_logits[:, 0]), 0.0)
    model = wm.WorldModelNet(PAR)
    fresh_pass = jax.jit(lambda p, z, a: model.apply(p, z, a, method=wm.WorldModelNet.predict_next_frame))
    for f in (1, T - 1):  # block of frame f (0-based) vs a fresh causal pass over steps 0..f-1 + the block
        fresh = fresh_pass(params, tokens[:, :f], actions[:, :f])
        np.testing.assert_allclose(np.asarray(out.token_logits[:, f]), np.asarray(fresh), atol=1e-5, rtol=1e-5)
    # Changing frame 3's tokens and action changes no block of frames <= 3 and does change frame 4's.
    other = wm.forward(params, tokens.at[:, 3].set((tokens[:, 3] + 1) % PAR.vocab_size),
                       actions.at[:, 3].set((actions[:, 3] + 1) % A), cfg=PAR)
    np.testing.assert_allclose(np.asarray(other.token_logits[:, :4]), np.asarray(out.token_logits[:, :4]),
                               atol=1e-6, rtol=0)
    assert float(jnp.abs(other.token_logits[:, 4] - out.token_logits[:, 4]).max()) > 1e-2
    # The real inputs' outputs (reward and done at the actions) are those of the same weights without blocks.
    seq_params = {"params": {k: v for k, v in params["params"].items() if k != "prediction_embed"}}
    plain = wm.forward(seq_params, tokens, actions, cfg=dataclasses.replace(PAR, decode="sequential"))
    np.testing.assert_allclose(np.asarray(out.reward_logits), np.asarray(plain.reward_logits), atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out.done_logits), np.asarray(plain.done_logits), atol=1e-5, rtol=1e-5)


# ---------------------------------------------------------------- parallel: imagination and training


def _full_forward(params, tokens, actions):
    """Forward over frames (B, F, K) with actions (B, F-1), padded to T frames."""
    b, f, _ = tokens.shape
    tokens = jnp.concatenate([tokens, jnp.zeros((b, T - f, K), jnp.int32)], axis=1)
    actions = jnp.concatenate([actions, jnp.zeros((b, T - f + 1), jnp.int32)], axis=1)
    return wm.forward(params, tokens, actions, cfg=PAR)


def test_parallel_imagination_equals_masked_forward_and_restarts_like_sequential(trained, batch):
    """C = 2, H = 8 > T - C: steps 0..3 fit (prefill 5 positions, 5 written + 4 looked ahead per step), before
    step 4 the cache restarts from the current frame, as the sequential rollout does."""
    params, _, _ = trained
    tokens, actions = batch
    ctx_t, ctx_a = tokens[:, :2], actions[:, :1]
    roll = imagination.imagine(params, _policy, jnp.zeros((), jnp.int32), ctx_t, ctx_a, 8, jax.random.key(4), 1.0, cfg=PAR,
                      reward_mode="mean", return_logits=True)
    assert roll.tokens.shape == (4, 9, K) and roll.token_logits.shape == (4, 8, K, PAR.vocab_size)
    np.testing.assert_array_equal(np.asarray(roll.tokens[:, 0]), np.asarray(ctx_t[:, -1]))
    before = _full_forward(params, jnp.concatenate([ctx_t[:, :1], roll.tokens[:, :5]], axis=1),
                           jnp.concatenate([ctx_a, roll.actions[:, :4]], axis=1))
    ref = np.asarray(before.token_logits[:, 2:6])
    assert ref.std() > 0.5  # trained, far from uniform: the comparison is not vacuous
    np.testing.assert_allclose(np.asarray(roll.token_logits[:, :4]), ref, atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.reward_logits[:, :4]), np.asarray(before.reward_logits[:, 1:5]),
                               atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.done_logits[:, :4]), np.asarray(before.done_logits[:, 1:5]),
                               atol=1e-4, rtol=1e-4)
    after = _full_forward(params, roll.tokens[:, 4:9], roll.actions[:, 4:8])
    np.testing.assert_allclose(np.asarray(roll.token_logits[:, 4:8]), np.asarray(after.token_logits[:, 1:5]),
                               atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.done_logits[:, 4:8]), np.asarray(after.done_logits[:, 0:4]),
                               atol=1e-4, rtol=1e-4)
    probs = jax.nn.softmax(roll.reward_logits, -1)
    np.testing.assert_allclose(np.asarray(roll.rewards), np.asarray(probs[..., 2] - probs[..., 0]), atol=1e-6)


def test_parallel_training_lowers_the_loss(trained):
    _, first, last = trained
    assert np.isfinite(list(last.values())).all()
    assert last["token_loss"] < 0.6 * first["token_loss"], (first, last)
    assert last["loss"] < 0.6 * first["loss"], (first, last)


# ---------------------------------------------------------------- bad values


def test_bad_decode_value_is_one_line():
    with pytest.raises(ConfigError) as err:
        override(experiments.get("dart", "cpu"), ["world_model.decode=fast"])
    text = str(err.value)
    assert "\n" not in text and "world_model.decode" in text and "'sequential'" in text and "'parallel'" in text
    with pytest.raises(ValueError, match="decode='parallel' needs context_steps >= 2"):
        dart_presets.world_model_tiny(A, decode="parallel", context_steps=1)
