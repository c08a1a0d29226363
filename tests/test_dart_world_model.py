"""Tests for jaxprior.dart.world_model: config, learning a toy token process, KV-cache imagination, errors.

Toy process: a marker at position p in [0, P) moves left/stay/right (actions 0/1/2) and is clipped at the
edges. A frame is K = 4 tokens [p, P + p, 2P + p % 2, 15]. Reaching p = P-1 gives reward +1 and ends the
episode (done); pushing left at p = 0 gives reward -1. Steps after the done are padding (mask False).
"""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import dart as dart_presets
from jaxprior.core.config import ConfigError, fields_without_doc
from jaxprior.dart import world_model as wm
from jaxprior.dart import imagination

P, A = 6, 3
CFG = dart_presets.world_model_tiny(A)  # K = 4, N = 16, 6 context steps, 32-d, 2 layers
K, T = CFG.tokens_per_frame, CFG.context_steps
TRAIN_STEPS, BATCH = 200, 32


def _frame(p):
    p = np.asarray(p)
    return np.stack([p, P + p, 2 * P + p % 2, np.full_like(p, 15)], axis=-1).astype(np.int32)


def _move(p, a):
    return np.clip(p + a - 1, 0, P - 1)


def _episodes(rng, n, steps=T):
    """n episodes of `steps` steps: tokens (n,T,K), actions, rewards, dones, mask; right-padded after a done."""
    pos = np.zeros((n, steps), np.int64)
    actions = rng.integers(0, A, size=(n, steps))
    rewards = np.zeros((n, steps), np.float32)
    dones = np.zeros((n, steps), bool)
    mask = np.zeros((n, steps), bool)
    p = rng.integers(1, P - 1, size=n)
    alive = np.ones(n, bool)
    for t in range(steps):
        pos[:, t] = np.where(alive, p, rng.integers(0, P, size=n))  # padding frames are random
        mask[:, t] = alive
        nxt = _move(p, actions[:, t])
        rewards[:, t] = np.where(nxt == P - 1, 1.0, np.where((p == 0) & (actions[:, t] == 0), -1.0, 0.0)) * alive
        dones[:, t] = (nxt == P - 1) & alive
        alive = alive & ~dones[:, t]
        p = nxt
    return dict(tokens=_frame(pos), actions=actions.astype(np.int32), rewards=rewards, dones=dones, mask=mask)


def _uniform_policy(carry, tokens, key):
    """Random actions; counts its calls in the carry and returns the first token as an extra."""
    action = jax.random.randint(key, (tokens.shape[0],), 0, A)
    return action, carry + 1, {"first": tokens[:, 0], "count": jnp.broadcast_to(carry, (tokens.shape[0],))}


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(0)
    state = wm.create_train_state(jax.random.key(0), CFG)
    data = _episodes(rng, 4096)
    first = last = None
    key = jax.random.key(1)
    for i in range(TRAIN_STEPS):
        idx = rng.integers(0, 4096, size=BATCH)
        batch = {k: jnp.asarray(v[idx]) for k, v in data.items()}
        state, metrics = wm.train_step(state, batch, jax.random.fold_in(key, i))
        if i == 0:
            first = {k: float(v) for k, v in metrics.items()}
    last = {k: float(v) for k, v in metrics.items()}
    return state, first, last


@pytest.fixture(scope="module")
def held_out():
    return {k: jnp.asarray(v) for k, v in _episodes(np.random.default_rng(123), 256).items()}


# ---------------------------------------------------------------- config


def test_paper_config_matches_table_3_7():
    cfg = dart_presets.world_model_paper(num_actions=9)
    assert (cfg.tokens_per_frame, cfg.vocab_size, cfg.context_steps, cfg.num_actions) == (16, 512, 20, 9)
    assert (cfg.weight_decay, cfg.learning_rate, cfg.grad_clip, cfg.batch_size, cfg.horizon) == (0.01, 1e-4, 10.0,
                                                                                                  64, 20)
    assert cfg.max_len == 340 and cfg.transformer == dart_presets.world_model_transformer()
    tc = dart_presets.world_model_transformer()  # Table 3.7's stack
    assert (tc.embed_dim, tc.num_layers, tc.num_heads, tc.max_len, tc.dropout, tc.attention_dropout) == (
        256, 10, 4, 340, 0.1, 0.1)
    assert fields_without_doc(wm.WorldModelConfig) == []
    with pytest.raises(ValueError, match="divisible by num_heads"):
        dart_presets.world_model_tiny(A, embed_dim=30, num_heads=4)
    with pytest.raises(ConfigError, match="dtype"):
        dart_presets.world_model_tiny(A, dtype="float16")
    flops = wm.train_step_flops(cfg)
    assert flops["tokens"] == 64 * 340 and flops["train"] == 3 * flops["forward"]
    assert flops["forward"] == flops["dense"] + flops["attention"] + flops["heads"]


def test_decay_mask_only_dense_kernels():
    params = wm.init(jax.random.key(0), CFG)
    flat = {jax.tree_util.keystr(p): v for p, v in jax.tree_util.tree_flatten_with_path(wm.decay_mask(params))[0]}
    decayed = {k for k, v in flat.items() if v}
    assert decayed and all(k.endswith("['kernel']") for k in decayed)
    assert all(v for k, v in flat.items() if k.endswith("['kernel']"))
    assert not any(v for k, v in flat.items() if "embed" in k or "ln_" in k or k.endswith("['bias']"))
    with_emb = wm.decay_mask(params, decay_embeddings=True)
    assert with_emb["params"]["token_embed"]["embedding"] and not with_emb["params"]["transformer"]["pos_embedding"]


# ---------------------------------------------------------------- learning


def test_forward_shapes_and_first_target_zero():
    params = wm.init(jax.random.key(2), CFG)
    data = _episodes(np.random.default_rng(5), 8)
    out = wm.forward(params, jnp.asarray(data["tokens"]), jnp.asarray(data["actions"]), cfg=CFG)
    assert out.token_logits.shape == (8, T, K, CFG.vocab_size)
    assert out.reward_logits.shape == (8, T, 3) and out.done_logits.shape == (8, T, 2)
    assert out.token_logits.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(out.token_logits[:, 0, 0]), 0.0)
    assert float(jnp.abs(out.token_logits[:, 1:]).max()) > 0.0


def test_loss_falls_and_greedy_accuracy_high(trained, held_out):
    state, first, last = trained
    assert int(state.step) == TRAIN_STEPS
    assert last["loss"] < 0.2 * first["loss"], (first["loss"], last["loss"])
    out = wm.forward(state.params, held_out["tokens"], held_out["actions"], cfg=CFG)
    pred = np.asarray(jnp.argmax(out.token_logits, -1))
    valid = np.broadcast_to(np.asarray(held_out["mask"])[:, :, None], pred.shape).copy()
    valid[:, 0, 0] = False
    acc = (pred == np.asarray(held_out["tokens"]))[valid].mean()
    assert acc > 0.9, acc
    mask = np.asarray(held_out["mask"])
    reward_pred = np.asarray(jnp.argmax(out.reward_logits, -1)) - 1
    assert (reward_pred == np.sign(np.asarray(held_out["rewards"])))[mask].mean() > 0.9


def test_termination_head_learns_done_signal(trained, held_out):
    state, _, _ = trained
    out = wm.forward(state.params, held_out["tokens"], held_out["actions"], cfg=CFG)
    p_done = np.asarray(jax.nn.softmax(out.done_logits, -1)[..., 1])
    mask, dones = np.asarray(held_out["mask"]), np.asarray(held_out["dones"])
    assert dones[mask].sum() >= 20  # the held-out set has enough episode ends to judge
    assert (p_done[mask & dones] > 0.5).mean() > 0.9
    assert (p_done[mask & ~dones] < 0.5).mean() > 0.97


def test_masked_padding_has_no_loss():
    params = wm.init(jax.random.key(3), CFG)
    data = {k: jnp.asarray(v) for k, v in _episodes(np.random.default_rng(7), 8).items()}
    mask = data["mask"].at[:, 3:].set(False)
    base, _ = wm.loss(params, data["tokens"], data["actions"], data["rewards"], data["dones"], mask, None, cfg=CFG)
    scrambled_tokens = data["tokens"].at[:, 3:].set((data["tokens"][:, 3:] + 5) % CFG.vocab_size)
    scrambled_rewards = data["rewards"].at[:, 3:].set(-1.0)
    other, _ = wm.loss(params, scrambled_tokens, data["actions"], scrambled_rewards, data["dones"], mask, None,
                       cfg=CFG)
    np.testing.assert_allclose(float(base), float(other), rtol=1e-6)
    changed, _ = wm.loss(params, scrambled_tokens, data["actions"], data["rewards"], data["dones"],
                         data["mask"].at[:, :].set(True), None, cfg=CFG)
    assert abs(float(changed) - float(base)) > 1e-4


# ---------------------------------------------------------------- imagination


def _context(n, c, seed):
    data = _episodes(np.random.default_rng(seed), 4 * n)
    keep = np.flatnonzero(data["mask"][:, c - 1] & ~data["dones"][:, : c - 1].any(axis=1))[:n]
    return jnp.asarray(data["tokens"][keep, :c]), jnp.asarray(data["actions"][keep, : c - 1])


@pytest.fixture(scope="module")
def rollouts(trained):
    state, _, _ = trained
    ctx_tokens, ctx_actions = _context(8, 2, seed=11)
    sampled = imagination.imagine(state.params, _uniform_policy, jnp.zeros((), jnp.int32), ctx_tokens, ctx_actions, 4,
                         jax.random.key(4), 1.0, cfg=CFG, reward_mode="mean", return_logits=True)
    greedy = imagination.imagine(state.params, _uniform_policy, jnp.zeros((), jnp.int32), ctx_tokens, ctx_actions, 4,
                        jax.random.key(5), 0.0, cfg=CFG, reward_mode="mean", return_logits=True)
    return state.params, ctx_tokens, ctx_actions, sampled, greedy


def test_rollout_shapes_and_policy_threading(rollouts):
    _, ctx_tokens, _, roll, _ = rollouts
    b, h = 8, 4
    assert roll.tokens.shape == (b, h + 1, K) and roll.tokens.dtype == jnp.int32
    assert roll.actions.shape == (b, h) and roll.rewards.shape == (b, h) and roll.dones.shape == (b, h)
    assert roll.dones.dtype == jnp.bool_ and roll.done_probs.shape == (b, h)
    assert roll.token_logits.shape == (b, h, K, CFG.vocab_size)
    np.testing.assert_array_equal(np.asarray(roll.tokens[:, 0]), np.asarray(ctx_tokens[:, -1]))
    assert int(roll.policy_carry) == h
    np.testing.assert_array_equal(np.asarray(roll.extras["count"]), np.tile(np.arange(h), (b, 1)))
    np.testing.assert_array_equal(np.asarray(roll.extras["first"]), np.asarray(roll.tokens[:, :h, 0]))
    assert int(roll.tokens.max()) < CFG.vocab_size and int(roll.actions.max()) < A


def _full_forward(params, tokens, actions):
    """Forward over frames (B, F, K) with actions (B, F-1), padded to context_steps frames."""
    b, f, _ = tokens.shape
    tokens = jnp.concatenate([tokens, jnp.zeros((b, T - f, K), jnp.int32)], axis=1)
    actions = jnp.concatenate([actions, jnp.zeros((b, T - f + 1), jnp.int32)], axis=1)
    return wm.forward(params, tokens, actions, cfg=CFG)


def test_imagination_with_cache_equals_full_forward(rollouts):
    params, ctx_tokens, ctx_actions, roll, _ = rollouts
    c, h = ctx_tokens.shape[1], roll.actions.shape[1]
    frames = jnp.concatenate([ctx_tokens[:, :-1], roll.tokens], axis=1)          # C + H = 6 frames
    out = _full_forward(params, frames, jnp.concatenate([ctx_actions, roll.actions], axis=1))
    ref = np.asarray(out.token_logits[:, c : c + h])
    assert ref.std() > 1.0  # trained, far from uniform: the comparison is not vacuous
    np.testing.assert_allclose(np.asarray(roll.token_logits), ref, atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.reward_logits), np.asarray(out.reward_logits[:, c - 1 : c - 1 + h]),
                               atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.done_logits), np.asarray(out.done_logits[:, c - 1 : c - 1 + h]),
                               atol=1e-4, rtol=1e-4)
    probs = jax.nn.softmax(roll.reward_logits, -1)
    np.testing.assert_allclose(np.asarray(roll.rewards), np.asarray(probs[..., 2] - probs[..., 0]), atol=1e-6)


def test_greedy_imagination_follows_true_dynamics(rollouts):
    _, _, _, _, roll = rollouts
    np.testing.assert_array_equal(np.asarray(roll.tokens[:, 1:]), np.asarray(jnp.argmax(roll.token_logits, -1)))
    tokens, actions = np.asarray(roll.tokens), np.asarray(roll.actions)
    p = tokens[:, 0, 0].astype(np.int64)
    alive = np.ones(len(p), bool)
    hits, total, reward_err = 0, 0, []
    for h in range(actions.shape[1]):
        nxt = _move(p, actions[:, h])
        true_r = np.where(nxt == P - 1, 1.0, np.where((p == 0) & (actions[:, h] == 0), -1.0, 0.0))
        reward_err.append(np.abs(np.asarray(roll.rewards[:, h]) - true_r)[alive])
        hits += (tokens[:, h + 1] == _frame(nxt)).all(axis=1)[alive].sum()
        total += alive.sum()
        alive = alive & (nxt != P - 1)
        p = nxt
    assert total >= 16 and hits / total > 0.9, (hits, total)
    assert np.concatenate(reward_err).mean() < 0.2


def test_cache_refresh_when_context_overflows(trained):
    """C + H > context_steps: before step 4 the cache is restarted from the current frame (IRIS)."""
    state, _, _ = trained
    ctx_tokens, ctx_actions = _context(8, 2, seed=12)
    roll = imagination.imagine(state.params, _uniform_policy, jnp.zeros((), jnp.int32), ctx_tokens, ctx_actions, 8,
                      jax.random.key(6), 1.0, cfg=CFG, reward_mode="mean", return_logits=True)
    assert roll.tokens.shape == (8, 9, K) and np.isfinite(np.asarray(roll.token_logits)).all()
    # prefill 2*5 - 2 = 8 positions, 5 per step: steps 0..3 fit into 30 positions, step 4 would not.
    before = _full_forward(state.params, jnp.concatenate([ctx_tokens[:, :1], roll.tokens[:, :5]], axis=1),
                           jnp.concatenate([ctx_actions, roll.actions[:, :4]], axis=1))
    np.testing.assert_allclose(np.asarray(roll.token_logits[:, :4]), np.asarray(before.token_logits[:, 2:6]),
                               atol=1e-4, rtol=1e-4)
    after = _full_forward(state.params, roll.tokens[:, 4:9], roll.actions[:, 4:8])
    np.testing.assert_allclose(np.asarray(roll.token_logits[:, 4:8]), np.asarray(after.token_logits[:, 1:5]),
                               atol=1e-4, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(roll.done_logits[:, 4:8]), np.asarray(after.done_logits[:, 0:4]),
                               atol=1e-4, rtol=1e-4)


# ---------------------------------------------------------------- errors


def test_bad_inputs_raise_clear_errors():
    params = wm.init(jax.random.key(0), CFG)
    d = {k: jnp.asarray(v) for k, v in _episodes(np.random.default_rng(1), 2).items()}
    args = (d["actions"], d["rewards"], d["dones"], d["mask"], None)
    with pytest.raises(ValueError, match=r"tokens must have shape \(\?, \?, 4\)"):
        wm.loss(params, d["tokens"][..., :3], *args, cfg=CFG)
    with pytest.raises(ValueError, match=r"tokens must lie in \[0, 16\)"):
        wm.loss(params, d["tokens"] + 16, *args, cfg=CFG)
    with pytest.raises(ValueError, match="tokens must be an integer array"):
        wm.loss(params, d["tokens"].astype(jnp.float32), *args, cfg=CFG)
    with pytest.raises(ValueError, match=r"actions must lie in \[0, 3\)"):
        wm.loss(params, d["tokens"], d["actions"] + 3, *args[1:], cfg=CFG)
    with pytest.raises(ValueError, match="mask must be a bool array"):
        wm.loss(params, d["tokens"], d["actions"], d["rewards"], d["dones"], d["mask"].astype(jnp.int32), None,
                cfg=CFG)
    with pytest.raises(ValueError, match=r"rewards must have shape \(2, 6\)"):
        wm.loss(params, d["tokens"], d["actions"], d["rewards"][:, :5], d["dones"], d["mask"], None, cfg=CFG)
    long = jnp.zeros((2, T + 1, K), jnp.int32)
    with pytest.raises(ValueError, match="1..6 steps"):
        wm.forward(params, long, jnp.zeros((2, T + 1), jnp.int32), cfg=CFG)
    with pytest.raises(TypeError, match="WorldModelConfig"):
        wm.forward(params, d["tokens"], d["actions"], cfg=CFG.transformer)
    state = wm.create_train_state(jax.random.key(0), CFG)
    with pytest.raises(ValueError, match=r"missing key\(s\) \['mask'\]"):
        wm.train_step(state, {k: v for k, v in d.items() if k != "mask"}, jax.random.key(0))

    ctx = d["tokens"][:, :2]
    zero = jnp.zeros((), jnp.int32)
    with pytest.raises(ValueError, match=r"context_actions must have shape \(2, 1\)"):
        imagination.imagine(params, _uniform_policy, zero, ctx, d["actions"][:, :2], 3, jax.random.key(0), cfg=CFG)
    with pytest.raises(ValueError, match="at most 5 context frames"):
        imagination.imagine(params, _uniform_policy, zero, d["tokens"], d["actions"][:, :5], 3, jax.random.key(0), cfg=CFG)
    with pytest.raises(ValueError, match="horizon must be a positive int"):
        imagination.imagine(params, _uniform_policy, zero, ctx, d["actions"][:, :1], 0, jax.random.key(0), cfg=CFG)
    with pytest.raises(ValueError, match="reward_mode"):
        imagination.imagine(params, _uniform_policy, zero, ctx, d["actions"][:, :1], 3, jax.random.key(0), cfg=CFG,
                   reward_mode="median")

    def bad_policy(carry, tokens, key):
        return jnp.zeros((tokens.shape[0], 1), jnp.int32), carry, {}

    with pytest.raises(ValueError, match=r"policy_fn must return actions of shape \(2,\)"):
        imagination.imagine(params, bad_policy, zero, ctx, d["actions"][:, :1], 3, jax.random.key(0), cfg=CFG)
