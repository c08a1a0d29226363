"""Tests of the DART policy and its actor-critic (jaxprior/dart/policy.py; thesis §3.3.3, Table 3.2, Table 3.8)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from experiments import dart as dart_presets
from jaxprior.core.config import ConfigError, fields_without_doc
from jaxprior.dart.policy import ActorCriticState, DartPolicy, ImaginedRollout

K = 4
VOCAB = 16
A = 3
B_LOSS = 16  # batch of every imagined rollout in this file (one compiled shape)


@pytest.fixture(scope="module")
def base():
    policy = DartPolicy(dart_presets.policy_tiny(A))
    return policy, policy.init(jax.random.PRNGKey(0))


def _tokens(key, shape):
    return jax.random.randint(key, shape, 0, VOCAB)


def _random_mem(key, b, d=32):
    return jax.random.normal(key, (b, d))


# ------------------------------------------------------------------------------------------------ config


def test_config_presets_and_validation():
    paper = dart_presets.policy_paper(6)
    enc = paper.encoder_config()
    assert (paper.vocab_size, paper.tokens_per_obs, paper.sequence_length) == (512, 16, 18)
    assert (enc.embed_dim, enc.num_layers, enc.num_heads, enc.dropout, enc.max_len) == (512, 6, 8, 0.2, 18)
    pol = dart_presets.policy_transformer()  # Table 3.8's stack
    assert (pol.embed_dim, pol.num_layers, pol.num_heads, pol.max_len, pol.dropout) == (512, 6, 8, 18, 0.2)
    assert pol.head_dim == 64 and hash(pol) == hash(dart_presets.policy_transformer()) and enc == pol
    assert (paper.gamma, paper.lam, paper.entropy_weight, paper.learning_rate, paper.grad_clip) == (
        0.995, 0.95, 0.001, 1e-4, 10.0)
    assert (paper.horizon, paper.temperature_train, paper.temperature_test) == (20, 1.0, 0.5)
    assert fields_without_doc(paper) == []
    assert dart_presets.policy_tiny(A).embed_dim == 32
    with pytest.raises(ConfigError, match="memory"):
        dart_presets.policy_tiny(A, memory="off")
    with pytest.raises(ConfigError, match="obs_mask_ratio"):
        dart_presets.policy_tiny(A, obs_mask_ratio=1.5)
    with pytest.raises(ConfigError, match="divisible"):
        dart_presets.policy_tiny(A, num_heads=3)
    assert dart_presets.policy_tiny(A, obs_mask_ratio=0.75).num_masked_tokens == 3


# ------------------------------------------------------------------------------------------------ shapes


def test_shapes_and_memory_chain(base):
    policy, params = base
    b = B_LOSS
    tok = _tokens(jax.random.PRNGKey(1), (b, 6, K))
    logits, value, mem = policy.step(params, policy.initial_memory(b), tok[:, 0], None, False)
    assert logits.shape == (b, A) and value.shape == (b,) and mem.shape == (b, 32)
    lg, vs, mems, last = policy.unroll(params, policy.initial_memory(b), tok, None, False)
    assert lg.shape == (b, 6, A) and vs.shape == (b, 6) and mems.shape == (b, 6, 32)
    np.testing.assert_allclose(lg[:, 0], logits, atol=1e-5)
    np.testing.assert_allclose(last, mems[:, -1], atol=1e-6)
    # MEM_t = h_t is fed to the next step: unrolling equals chaining step by hand.
    _, _, mem1 = policy.step(params, mem, tok[:, 1], None, False)
    np.testing.assert_allclose(mems[:, 1], mem1, atol=1e-5)
    # burn_in over 5 frames then one step == the 6th step of the unroll.
    m5 = policy.burn_in(params, tok[:, :5], jnp.ones((b, 5), bool))
    lg6, _, _ = policy.step(params, m5, tok[:, 5], None, False)
    np.testing.assert_allclose(lg6, lg[:, 5], atol=1e-5)
    # A False mask on the last context frame restarts the memory from zeros; one in the middle restarts it
    # there (burn-in from frame 3 on alone gives the same memory).
    mask = jnp.ones((b, 5), bool).at[:, -1].set(False)
    np.testing.assert_array_equal(policy.burn_in(params, tok[:, :5], mask=mask), policy.initial_memory(b))
    mid = jnp.ones((b, 5), bool).at[:, 2].set(False)
    fresh = jnp.ones((b, 5), bool).at[:, :3].set(False)
    np.testing.assert_allclose(policy.burn_in(params, tok[:, :5], mid), policy.burn_in(params, tok[:, :5], fresh),
                               atol=1e-5)
    assert float(jnp.max(jnp.abs(policy.burn_in(params, tok[:, :5], mid) - m5))) > 1e-4
    with pytest.raises(ValueError, match=r"tokens must have shape \(B, K\) with K=4"):
        policy.step(params, policy.initial_memory(b), tok[:, 0, :3], None, False)
    with pytest.raises(ValueError, match="mem must have shape"):
        policy.step(params, policy.initial_memory(b + 1), tok[:, 0], None, False)


def test_policy_fn_and_attention_map(base):
    policy, params = base
    b = B_LOSS
    tok = _tokens(jax.random.PRNGKey(2), (b, K))
    fn = policy.policy_fn(params, 0.5)
    action, carry, extras = fn(policy.initial_memory(b), tok, jax.random.PRNGKey(3))
    assert action.shape == (b,) and action.dtype == jnp.int32 and carry.shape == (b, 32)
    assert set(extras) == {"logits", "value", "entropy", "log_prob"}
    assert bool(jnp.all((action >= 0) & (action < A)))
    # entropy is that of softmax(logits / 0.5)
    p = jax.nn.softmax(extras["logits"] / 0.5)
    np.testing.assert_allclose(extras["entropy"], -jnp.sum(p * jnp.log(p), -1), atol=1e-5)
    # epsilon = 1: actions are uniform regardless of the logits.
    fn_eps = jax.jit(policy.policy_fn(params, 1.0, epsilon=1.0))
    same = jnp.tile(tok[:1], (b, 1))
    acts = np.concatenate([np.asarray(fn_eps(policy.initial_memory(b), same, jax.random.PRNGKey(i))[0])
                           for i in range(200)])
    counts = np.bincount(acts, minlength=A) / acts.size
    np.testing.assert_allclose(counts, np.full(A, 1 / A), atol=0.04)

    amap, share = policy.attention_map(params, _random_mem(jax.random.PRNGKey(5), b), tok)
    assert amap.shape == (K + 2, K + 2)
    np.testing.assert_allclose(amap.sum(-1), np.ones(K + 2), atol=1e-5)
    assert float(share) == pytest.approx(float(amap[0, -1])) and 0.0 < float(share) < 1.0


# ------------------------------------------------------------------------------------------------ ablations


def test_masked_memory_ignores_mem(base):
    on_policy, on_params = base
    masked = DartPolicy(dart_presets.policy_tiny(A, memory="masked"))
    params = masked.init(jax.random.PRNGKey(0))
    tok = _tokens(jax.random.PRNGKey(6), (B_LOSS, K))
    m1, m2 = _random_mem(jax.random.PRNGKey(7), B_LOSS), _random_mem(jax.random.PRNGKey(8), B_LOSS)
    out1 = masked.step(params, m1, tok, None, False)
    out2 = masked.step(params, m2, tok, None, False)
    for a, b in zip(out1, out2):
        np.testing.assert_array_equal(a, b)
    # control: with the memory on, the same change of MEM changes the output
    on1 = on_policy.step(on_params, m1, tok, None, False)[0]
    on2 = on_policy.step(on_params, m2, tok, None, False)[0]
    assert float(jnp.max(jnp.abs(on1 - on2))) > 1e-5
    amap, share = masked.attention_map(params, m1, tok)
    assert float(share) == 0.0 and float(jnp.max(amap[:, -1])) == 0.0


def test_no_positional_encoding_is_permutation_equivariant(base):
    nope = DartPolicy(dart_presets.policy_tiny(A, positional_encoding=False))
    params = nope.init(jax.random.PRNGKey(0))
    assert "pos_embedding" not in params["params"]["encoder"]
    tok = jnp.tile(jnp.array([[1, 2, 3, 4], [5, 6, 7, 8]]), (B_LOSS // 2, 1))
    perm = jnp.array([2, 0, 3, 1])
    mem = _random_mem(jax.random.PRNGKey(9), B_LOSS)
    y = nope.encode(params, mem, tok)
    yp = nope.encode(params, mem, tok[:, perm])
    np.testing.assert_allclose(yp[:, 1:K + 1], y[:, 1:K + 1][:, perm], atol=1e-5)  # equivariant rows
    np.testing.assert_allclose(yp[:, 0], y[:, 0], atol=1e-5)  # CLS pooled: invariant
    np.testing.assert_allclose(nope.step(params, mem, tok[:, perm], None, False)[0],
                               nope.step(params, mem, tok, None, False)[0], atol=1e-5)
    # control: learned E_pos breaks the invariance
    policy, pe_params = base
    d = policy.step(pe_params, mem, tok[:, perm], None, False)[2] - policy.step(pe_params, mem, tok, None, False)[2]
    assert float(jnp.max(jnp.abs(d))) > 1e-4


def test_full_observation_mask_ignores_tokens():
    policy = DartPolicy(dart_presets.policy_tiny(A, obs_mask_ratio=1.0))
    params = policy.init(jax.random.PRNGKey(0))
    mem = _random_mem(jax.random.PRNGKey(10), B_LOSS)
    t1, t2 = _tokens(jax.random.PRNGKey(11), (B_LOSS, K)), _tokens(jax.random.PRNGKey(12), (B_LOSS, K))
    key = jax.random.PRNGKey(13)
    out1 = policy.step(params, mem, t1, key, True)
    out2 = policy.step(params, mem, t2, key, True)
    for a, b in zip(out1, out2):
        np.testing.assert_array_equal(a, b)
    # the MEM token is still read (the agent "attends solely to the memory token", §3.4.3)
    other = policy.step(params, _random_mem(jax.random.PRNGKey(15), B_LOSS), t1, key, True)[0]
    assert float(jnp.max(jnp.abs(other - out1[0]))) > 1e-5
    # train=False does not mask (obs_mask_at_test=False): tokens matter again
    e1 = policy.step(params, mem, t1, None, False)[0]
    e2 = policy.step(params, mem, t2, None, False)[0]
    assert float(jnp.max(jnp.abs(e1 - e2))) > 1e-5
    # a partial ratio masks exactly round(r K) tokens per example
    half = DartPolicy(dart_presets.policy_tiny(A, obs_mask_ratio=0.5))
    mask = half._token_mask(jax.random.PRNGKey(14), B_LOSS, True)
    np.testing.assert_array_equal(np.asarray(mask).sum(-1), np.full(B_LOSS, K - 2))
    assert len({tuple(r) for r in np.asarray(mask)}) > 1  # drawn per example


# ------------------------------------------------------------------------------------------------ loss


def _rollout(policy, b, h, key):
    k1, k2, k3 = jax.random.split(key, 3)
    return ImaginedRollout(tokens=_tokens(k1, (b, h + 1, K)), actions=jax.random.randint(k2, (b, h), 0, A),
                           rewards=jax.random.normal(k3, (b, h)), dones=jnp.zeros((b, h)).at[0, 2].set(1.0),
                           mem=policy.initial_memory(b))


def test_loss_masks_steps_after_an_end_and_differentiates_the_memory_chain(base):
    policy, params = base
    h = policy.config.horizon
    ro = _rollout(policy, B_LOSS, h, jax.random.PRNGKey(20))
    loss, metrics = policy.actor_critic_loss(params, ro, jax.random.PRNGKey(21))
    assert math.isfinite(float(loss))
    assert float(metrics["valid_fraction"]) == pytest.approx((B_LOSS * h - (h - 3)) / (B_LOSS * h))
    # what happens in row 0 after its end at step 2 does not change the loss
    changed = ro.replace(rewards=ro.rewards.at[0, 3:].set(100.0), actions=ro.actions.at[0, 3:].set(0),
                         tokens=ro.tokens.at[0, 4:].set(0))
    loss2, _ = policy.actor_critic_loss(params, changed, jax.random.PRNGKey(21))
    assert float(loss2) == pytest.approx(float(loss), rel=1e-5)
    # but a reward before the end does
    loss3, _ = policy.actor_critic_loss(params, ro.replace(rewards=ro.rewards.at[0, 1].add(5.0)),
                                        jax.random.PRNGKey(21))
    assert abs(float(loss3) - float(loss)) > 1e-3

    # gradient reaches step 0's tokens embedding through MEM: the loss on the last step alone depends on z_0
    def last_value(t0):
        tok = ro.tokens.at[:, 0].set(t0)
        return policy.unroll(params, ro.mem, tok, None, False)[1][:, -1]

    v_a = last_value(jnp.ones((B_LOSS, K), jnp.int32))
    v_b = last_value(jnp.full((B_LOSS, K), 9, jnp.int32))
    assert float(jnp.max(jnp.abs(v_a - v_b))) > 0.0


def test_codebook_embedding_is_frozen_and_refreshable():
    cfg = dart_presets.policy_tiny(A, token_embedding="codebook", codebook_dim=8)
    policy = DartPolicy(cfg)
    book = jax.random.normal(jax.random.PRNGKey(30), (VOCAB, 8))
    with pytest.raises(ValueError, match="needs the tokenizer codebook"):
        policy.init(jax.random.PRNGKey(0))
    params = policy.init(jax.random.PRNGKey(0), book)
    np.testing.assert_array_equal(params["params"]["codebook"], book)
    tok = _tokens(jax.random.PRNGKey(31), (B_LOSS, K))
    mem = policy.initial_memory(B_LOSS)

    def objective(p):
        logits, value, _ = policy.step(p, mem, tok, None, False)
        return jnp.sum(logits[:, 0]) + jnp.sum(value)

    grads = jax.jit(jax.grad(objective))(params)
    assert float(jnp.max(jnp.abs(grads["params"]["codebook"]))) == 0.0
    assert float(jnp.max(jnp.abs(grads["params"]["codebook_proj"]["kernel"]))) > 0.0
    before = policy.step(params, mem, tok, None, False)[0]
    after = policy.step(policy.set_codebook(params, -book), mem, tok, None, False)[0]
    assert float(jnp.max(jnp.abs(before - after))) > 1e-6
    with pytest.raises(ValueError, match=r"codebook must have shape \(16, 8\)"):
        policy.set_codebook(params, book[:, :4])


# ------------------------------------------------------------------------------------------------ learning


def _memory_task_accuracy(memory: str, steps: int = 100):
    """Cue (token 1 or 2 in all K slots) shown only at step 0; step 1 shows filler 3 whatever the cue; the
    target action at step 1 is cue - 1. Trained supervised (cross-entropy at step 1, through the MEM chain)
    with the tiny config's Adam step size 1e-3 (with the memory on, 100 steps reach a loss of 0.016)."""
    policy = DartPolicy(dart_presets.policy_tiny(2, memory=memory))
    params = policy.init(jax.random.PRNGKey(0))
    cue = jnp.array([1, 2] * 8)
    tokens = jnp.full((16, 2, K), 3).at[:, 0, :].set(cue[:, None])
    target = cue - 1
    mem0 = policy.initial_memory(16)
    opt = optax.adam(policy.config.learning_rate)

    def loss_fn(p):
        logits = policy.unroll_inline(p, mem0, tokens, None, False)[0][:, -1]
        return -jnp.mean(jnp.take_along_axis(jax.nn.log_softmax(logits), target[:, None], -1))

    @jax.jit
    def train(p):
        def body(carry, _):
            p, s = carry
            loss, g = jax.value_and_grad(loss_fn)(p)
            u, s = opt.update(g, s, p)
            return (optax.apply_updates(p, u), s), loss
        (p, _), losses = jax.lax.scan(body, (p, opt.init(p)), None, length=steps)
        logits = policy.unroll_inline(p, mem0, tokens, None, False)[0][:, -1]
        return jnp.mean(jnp.argmax(logits, -1) == target), losses[-1]

    acc, loss = train(params)
    return float(acc), float(loss)


def test_memory_task_needs_the_mem_token():
    acc_on, loss_on = _memory_task_accuracy("on")
    acc_masked, loss_masked = _memory_task_accuracy("masked")
    assert acc_on == 1.0 and loss_on < 0.1
    assert acc_masked == 0.5 and loss_masked > math.log(2) - 1e-3


def test_actor_critic_learns_the_rewarded_action(base):
    """Imagined MDP: each step shows state 3 or 5 (all K tokens), reward 1 for action 0 in state 3."""
    policy, _ = base
    cfg = policy.config
    state = policy.init_train_state(jax.random.PRNGKey(0))
    b, h = B_LOSS, cfg.horizon

    @jax.jit
    def imagine(params, key):
        k_s, k_a = jax.random.split(key)
        states = jnp.where(jax.random.bernoulli(k_s, 0.5, (b, h + 1)), 3, 5)
        tokens = jnp.repeat(states[..., None], K, axis=-1)
        fn = policy.policy_fn(params, cfg.temperature_train)

        def body(mem, inp):
            tok, k = inp
            action, mem, extras = fn(mem, tok, k)
            return mem, (action, jax.nn.softmax(extras["logits"])[:, 0])

        _, (actions, p0) = jax.lax.scan(body, policy.initial_memory(b),
                                        (jnp.swapaxes(tokens[:, :h], 0, 1), jax.random.split(k_a, h)))
        actions, p0 = actions.T, p0.T
        rewards = ((states[:, :h] == 3) & (actions == 0)).astype(jnp.float32)
        in3 = states[:, :h] == 3
        p_right = jnp.sum(jnp.where(in3, p0, 0.0)) / jnp.maximum(jnp.sum(in3), 1)
        rollout = ImaginedRollout(tokens=tokens, actions=actions, rewards=rewards, dones=jnp.zeros((b, h)),
                                  mem=policy.initial_memory(b))
        return rollout, p_right

    key = jax.random.PRNGKey(1)
    history = []
    for i in range(80):
        key, k_im, k_tr = jax.random.split(key, 3)
        rollout, p_right = imagine(state.params, k_im)
        history.append(float(p_right))
        state, metrics = policy.train_step(state, rollout, k_tr)
    assert isinstance(state, ActorCriticState) and int(state.step) == 80
    assert np.isfinite(float(metrics["loss"]))
    first, last = np.mean(history[:3]), np.mean(history[-5:])
    assert first < 0.45  # starts near uniform (1/3)
    assert last > 0.8 and last - first > 0.4
