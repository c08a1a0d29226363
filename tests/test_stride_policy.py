"""STRIDE policy (thesis Alg. 4.1, Eq. 4.2-4.9): quantisation, composer, mixture, freezing, EMA, growth."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core.config import ConfigError
from jaxprior.core.ppo import PPOConfig, make_train
from jaxprior.core.env import EnvState
from jaxprior.envs.toy import PointEnv
from experiments.stride import paper_ppo_config, paper_stride_config
from jaxprior.stride.policy import (
    StrideConfig,
    StridePolicy,
    codebook_from_params,
    set_code_enabled,
)

FRAMES = 3
TINY = dict(
    frame_size=2, goal_size=1, action_size=1, window_frames=FRAMES, gru_width=8, state_hidden=(16,), state_latent=8,
    task_hidden=(16,), task_latent=6, codeword_dim=8, codes_per_behaviour=4, max_behaviours=3,
    composer_hidden=(16,), decoder_hidden=(16,), critic_hidden=(16,),
)


def _cfg(**kw):
    return StrideConfig(**{**TINY, **kw})


def _obs(cfg, n, seed=1):
    return jax.random.normal(jax.random.PRNGKey(seed), (n, cfg.observation_size))


def _np(x):
    return np.asarray(jax.device_get(x))


def _unit(x):
    x = np.asarray(x, np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _hand_parts(policy, params, obs):
    """Recompute Alg. 4.1 lines 1-5 from the flax modules, independently of StridePolicy._forward."""
    c, k = policy.config, policy.behaviour
    slot = params["slots"][f"slot_{k - 1}"]
    window = obs[:, : c.window_size].reshape(obs.shape[0], c.window_frames, c.frame_size)
    goal = obs[:, c.window_size:]
    h, z_state = policy.state_encoder.apply(slot["state"], window)
    z_task = policy.task_encoder.apply(slot["task"], goal)
    z_code = policy.projection.apply(slot["proj"], z_task) if policy.projection is not None else z_task
    logits = policy.composer.apply(slot["composer"], jnp.concatenate([z_state, z_task], -1))
    w = np.asarray(jax.nn.softmax(np.where(np.arange(c.max_behaviours) < k, logits, -np.inf), -1))
    return h, z_state, z_task, z_code, w


def _brute_best(cb, z_code, allowed):
    """argmax cosine over the allowed codes, by a Python loop."""
    codes, z = _np(cb.codes), _np(z_code)
    out = []
    for zi in z:
        best, best_s = -1, -np.inf
        for i in range(codes.shape[0]):
            if not allowed[i]:
                continue
            s = float(zi @ codes[i] / (np.linalg.norm(zi) * np.linalg.norm(codes[i])))
            if s > best_s:
                best, best_s = i, s
        out.append(best)
    return np.array(out)


# ----------------------------------------------------------------------------------------------------


def test_config_paper_preset_and_validation():
    p = paper_stride_config(frame_size=10, goal_size=3, action_size=28)
    assert (p.gru_width, p.state_latent, p.task_latent, p.codeword_dim) == (256, 128, 128, 128)
    assert (p.codes_per_behaviour, p.max_behaviours, p.query, p.grow_copy) == (16, 8, "union", False)  # Alg. 4.1
    assert p.observation_size == 4 * 10 + 3 and p.capacity == 128
    assert StridePolicy(p, 1).projection is None  # z_task is already in codebook space (128 = 128)
    ppo = paper_ppo_config()
    assert (ppo.num_envs * ppo.rollout_length, ppo.batch_size // ppo.num_minibatches, ppo.update_epochs) == (4096, 256, 5)
    assert (ppo.learning_rate, ppo.gamma, ppo.gae_lambda, ppo.num_updates) == (1e-4, 0.95, 0.95, 2500)
    with pytest.raises(ConfigError, match="init_std"):
        _cfg(init_std=1e-3, min_std=1e-3)
    with pytest.raises(ConfigError, match="query"):
        _cfg(query="nearest")
    with pytest.raises(ValueError, match=r"behaviour must be in \[1, max_behaviours=3\]"):
        StridePolicy(_cfg(), 4)


def test_observation_size_is_validated():
    cfg = _cfg()
    pol = StridePolicy(cfg, 1)
    with pytest.raises(ValueError, match=r"3\*2 \+ 1 = 7"):
        pol.init(jax.random.PRNGKey(0), 8)
    params = pol.init(jax.random.PRNGKey(0), 7)
    with pytest.raises(ValueError, match=r"got shape \(4, 6\)"):
        pol.apply(params, jnp.zeros((4, 6)))
    with pytest.raises(ValueError, match="needs 2 codebook slices"):
        StridePolicy(cfg, 2).apply(params, jnp.zeros((4, 7)))


@pytest.mark.parametrize("query", ["union", "per_slice"])
def test_quantisation_is_max_cosine_over_enabled_codes_of_slices_up_to_k(query):
    cfg = _cfg(query=query)
    # params of behaviour 3 (3 slices), used by behaviour 2: slice 2 must never be queried
    params = StridePolicy(cfg, 3).init(jax.random.PRNGKey(0), cfg.observation_size)
    pol = StridePolicy(cfg, 2)
    obs = _obs(cfg, 64)
    cb = codebook_from_params(params["codebook"], cfg)
    slice_id = _np(cb.slice_id)
    z_code = _hand_parts(pol, params, obs)[3]

    tr = pol.policy_trace(params, obs)
    for j in range(2):  # per-slice nearest (Eq. 4.6), both modes report it
        np.testing.assert_array_equal(_np(tr["slice_codes"])[:, j], _brute_best(cb, z_code, slice_id == j))
    assert (_np(tr["slice_codes"])[:, 2] == -1).all()
    if query == "union":
        np.testing.assert_array_equal(_np(tr["code"]), _brute_best(cb, z_code, slice_id < 2))

    # codeword surgery: disable every code chosen so far in slice 0 plus one of slice 1
    chosen = np.unique(_np(tr["slice_codes"])[:, :2])
    off = sorted(set(int(i) for i in chosen if slice_id[i] == 0) | {int(chosen[slice_id[chosen] == 1][0])})
    params_off = set_code_enabled(params, cfg, off, False)
    cb_off = codebook_from_params(params_off["codebook"], cfg)
    allowed = (slice_id < 2) & _np(cb_off.enabled)
    tr2 = pol.policy_trace(params_off, obs)
    f2 = pol.forward(params_off, obs)
    picked = np.concatenate([_np(tr2["code"]), _np(tr2["slice_codes"])[:, :2].ravel()])
    assert not set(picked.tolist()) & set(off)
    for j in range(2):
        np.testing.assert_array_equal(_np(tr2["slice_codes"])[:, j], _brute_best(cb_off, z_code, allowed & (slice_id == j)))
    if query == "union":
        np.testing.assert_array_equal(_np(tr2["code"]), _brute_best(cb_off, z_code, allowed))
        feed = _np(cb.codes)[_np(tr2["code"])]
        for j in range(2):  # the same e* goes to every decoder (Alg. 4.1 line 8)
            np.testing.assert_allclose(_np(f2.decoder_inputs[j]), _unit(feed), atol=1e-5)
    else:
        for j in range(2):  # slice j's nearest code goes to D_j
            feed = _np(cb.codes)[_np(tr2["slice_codes"])[:, j]]
            np.testing.assert_allclose(_np(f2.decoder_inputs[j]), _unit(feed), atol=1e-5)


@pytest.mark.parametrize("query", ["union", "per_slice"])
def test_composer_mixture_mean_sigma_and_commitment_by_hand(query):
    cfg = _cfg(query=query, max_behaviours=3)
    pol = StridePolicy(cfg, 2)
    params = pol.init(jax.random.PRNGKey(3), cfg.observation_size)
    obs = _obs(cfg, 32, seed=4)
    out = pol.apply(params, obs)
    h, _, _, z_code, w = _hand_parts(pol, params, obs)

    np.testing.assert_allclose(w.sum(-1), 1.0, rtol=1e-6)
    assert (w[:, 2] == 0).all() and (w[:, :2] > 0).all()
    tr = pol.policy_trace(params, obs)
    np.testing.assert_allclose(_np(tr["weights"]), w, rtol=1e-5, atol=1e-7)

    cb = codebook_from_params(params["codebook"], cfg)
    codes, sid = _np(cb.codes), _np(cb.slice_id)
    zn = _unit(_np(z_code))
    if query == "union":
        e_star = _unit(codes[_brute_best(cb, z_code, (sid >= 0) & (sid < 2))])
        feeds = [e_star, e_star]
        commit = np.mean(np.sum((zn - e_star) ** 2, -1))
    else:
        feeds = [_unit(codes[_brute_best(cb, z_code, sid == j)]) for j in range(2)]
        commit = sum(np.mean(np.sum((zn - e) ** 2, -1)) for e in feeds)  # Eq. 4.9
    mus, raws = [], []
    for j in range(2):
        o = _np(pol.decoder.apply(params["slots"][f"slot_{j}"]["decoder"], jnp.concatenate([feeds[j], h], -1)))
        mus.append(o[:, :1])
        raws.append(o[:, 1:])
    loc = w[:, :1] * mus[0] + w[:, 1:2] * mus[1]  # Eq. 4.7-4.8
    np.testing.assert_allclose(_np(out.dist.loc), loc, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(_np(out.dist.scale), np.exp(raws[1]) + cfg.min_std, rtol=1e-5)  # σ = σ_k
    assert not np.allclose(np.exp(raws[0]), np.exp(raws[1]))  # so σ_1 would have been distinguishable
    np.testing.assert_allclose(float(out.aux_loss), cfg.commitment_weight * commit, rtol=1e-4)
    assert out.value.shape == (32,)
    np.testing.assert_allclose(float(out.aux["w/0"]), w[:, 0].mean(), rtol=1e-5)


@pytest.mark.parametrize(
    "std_param,dist,critic_input,decoder_state",
    [("exp", "clipped_gaussian", "obs", "hidden"), ("softplus", "tanh_gaussian", "latent", "z_state")],
)
def test_fresh_policy_std_distribution_and_options(std_param, dist, critic_input, decoder_state):
    cfg = _cfg(std_param=std_param, distribution=dist, init_std=0.3, critic_input=critic_input,
               decoder_state=decoder_state, gru_width=12)
    pol = StridePolicy(cfg, 1)
    params = pol.init(jax.random.PRNGKey(0), cfg.observation_size)
    obs = _obs(cfg, 16).reshape(2, 8, -1)  # any leading dims
    out = pol.apply(params, obs)
    assert out.dist.loc.shape == (2, 8, 1) and out.value.shape == (2, 8)
    assert type(out.dist).__name__ == {"clipped_gaussian": "ClippedGaussian", "tanh_gaussian": "TanhGaussian"}[dist]
    np.testing.assert_allclose(_np(out.dist.scale), 0.3, rtol=0.05)
    np.testing.assert_allclose(_np(pol.value(params, obs)), _np(out.value), rtol=1e-6)
    state_in = 12 if decoder_state == "hidden" else cfg.state_latent
    kernel = params["slots"]["slot_0"]["decoder"]["params"]["dense_0"]["kernel"]
    assert kernel.shape[0] == cfg.codeword_dim + state_in
    critic_in = cfg.observation_size if critic_input == "obs" else cfg.state_latent + cfg.task_latent
    assert params["slots"]["slot_0"]["critic"]["params"]["dense_0"]["kernel"].shape[0] == critic_in


def test_straight_through_gradients_reach_the_task_encoder_not_the_codes():
    cfg = _cfg()
    pol = StridePolicy(cfg, 2)
    params = pol.init(jax.random.PRNGKey(0), cfg.observation_size)
    obs = _obs(cfg, 16)

    def loss(p):
        out = pol.apply(p, obs)
        return jnp.sum(out.dist.loc ** 2) + out.aux_loss

    g = jax.grad(loss)(params)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(g["codebook"]))
    assert max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(g["slots"]["slot_1"]["task"])) > 0
    assert max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(g["slots"]["slot_1"]["state"])) > 0


def test_trainable_mask_marks_only_the_current_slot():
    cfg = _cfg()
    pol = StridePolicy(cfg, 2)
    params = pol.init(jax.random.PRNGKey(0), cfg.observation_size)
    mask = pol.trainable_mask(params)
    assert jax.tree.structure(mask) == jax.tree.structure(params)
    assert all(jax.tree.leaves(mask["slots"]["slot_1"]))
    assert not any(jax.tree.leaves(mask["slots"]["slot_0"]))  # D_1 and the rest of slot 0 frozen
    assert not any(jax.tree.leaves(mask["slots"]["slot_2"]))
    assert not any(jax.tree.leaves(mask["codebook"]))


def test_post_update_ema_moves_only_the_newest_slice():
    cfg = _cfg(codes_per_behaviour=4, ema_decay=0.5)
    p1 = StridePolicy(cfg, 1)
    obs = _obs(cfg, 96, seed=7)
    params1 = p1.init(jax.random.PRNGKey(0), cfg.observation_size)
    # grow seeds slice 1 at task latents of these observations, so slice 1 wins some of them (union query)
    params2 = p1.grow(params1, jax.random.PRNGKey(5), obs)
    p2 = p1.next_behaviour()
    before = codebook_from_params(params2["codebook"], cfg)
    new, metrics = jax.jit(p2.post_update)(params2, obs.reshape(4, 24, -1), jax.random.PRNGKey(6))
    after = codebook_from_params(new["codebook"], cfg)
    sid = _np(before.slice_id)
    s0, s1, free = sid == 0, sid == 1, sid < 0
    for name in ("codes", "ema_count", "ema_sum"):
        b, a = _np(getattr(before, name)), _np(getattr(after, name))
        np.testing.assert_array_equal(a[s0], b[s0])
        np.testing.assert_array_equal(a[free], b[free])
        assert not np.array_equal(a[s1], b[s1]), name
    cos = np.sum(_np(after.codes)[s1] * _np(before.codes)[s1], axis=-1)
    assert (1.0 - cos).max() > 1e-3  # a code that received other samples turned towards them
    np.testing.assert_array_equal(_np(after.frozen), _np(before.frozen))
    assert _np(after.frozen)[s0].all() and not _np(after.frozen)[s1].any()
    assert 0.0 < float(metrics["newest_slice_frac"]) <= 1.0
    # usage counts every selection (frozen codes included), one per sample in union mode
    assert int(_np(after.usage).sum()) == 96
    np.testing.assert_allclose(np.linalg.norm(_np(after.codes)[s1], axis=-1), 1.0, rtol=1e-5)


def test_grow_keeps_the_tree_and_prepares_the_next_behaviour():
    cfg = _cfg()
    p2 = StridePolicy(cfg, 2)
    params = p2.init(jax.random.PRNGKey(0), cfg.observation_size)
    obs = _obs(cfg, 40)
    grown = p2.grow(params, jax.random.PRNGKey(1), obs)
    shapes = lambda t: jax.tree.map(lambda x: (x.shape, x.dtype), t)  # noqa: E731
    assert jax.tree.structure(grown) == jax.tree.structure(params)
    assert shapes(grown) == shapes(params)
    cb = codebook_from_params(grown["codebook"], cfg)
    sid, frozen = _np(cb.slice_id), _np(cb.frozen)
    assert int(cb.num_slices) == 3 and (sid == 2).sum() == cfg.codes_per_behaviour
    assert frozen[sid == 0].all() and frozen[sid == 1].all() and not frozen[sid == 2].any()
    # new codes are normalised task latents of some of the observations (grow_init='latent')
    z = _unit(_np(_hand_parts(p2, params, obs)[3]))
    new_codes = _np(cb.codes)[sid == 2]
    assert np.max(new_codes @ z.T, axis=1).min() > 1 - 1e-5
    # slot 2 starts as a copy of slot 1's encoders/composer/critic; its decoder stays fresh
    for name in ("state", "task", "proj", "composer", "critic"):
        for a, b in zip(jax.tree.leaves(grown["slots"]["slot_2"][name]), jax.tree.leaves(params["slots"]["slot_1"][name])):
            np.testing.assert_array_equal(_np(a), _np(b))
    for a, b in zip(jax.tree.leaves(grown["slots"]["slot_2"]["decoder"]), jax.tree.leaves(params["slots"]["slot_2"]["decoder"])):
        np.testing.assert_array_equal(_np(a), _np(b))
    # the next behaviour runs on the grown params, with the same compiled function shapes
    out = jax.jit(p2.next_behaviour().apply)(grown, obs)
    assert out.dist.loc.shape == (40, 1)
    with pytest.raises(ValueError, match="last preallocated slot"):
        StridePolicy(cfg, 3).grow(grown, jax.random.PRNGKey(2))
    with pytest.raises(ValueError, match="exactly 2 codebook slices"):
        p2.grow(grown, jax.random.PRNGKey(2))
    fresh = dataclasses.replace(cfg, grow_copy=False, grow_init="random")
    g2 = StridePolicy(fresh, 2).grow(params, jax.random.PRNGKey(1))
    a = jax.tree.leaves(g2["slots"]["slot_2"]["state"])[0]
    assert np.array_equal(_np(a), _np(jax.tree.leaves(params["slots"]["slot_2"]["state"])[0]))


# ----------------------------------------------------------------------------------------------------
# PPO through jaxprior.core.ppo.make_train on a windowed PointEnv


class WindowPointEnv:
    """PointEnv whose observation is [last FRAMES point observations (oldest first), goal]."""

    discrete = False
    action_size = 1
    observation_size = FRAMES * 2 + 1

    def __init__(self):
        self.inner = PointEnv()

    def _obs(self, window, goal):
        return jnp.concatenate([window.reshape(-1), goal[None]])

    def reset(self, key):
        k1, k2 = jax.random.split(key)
        s = self.inner.reset(k1)
        goal = jax.random.uniform(k2, (), minval=-1.0, maxval=1.0)
        window = jnp.tile(s.obs[None], (FRAMES, 1))
        return EnvState(inner=(s, window, goal), obs=self._obs(window, goal), reward=s.reward,
                        terminated=s.terminated, info=s.info)

    def step(self, state, action):
        s, window, goal = state.inner
        s = self.inner.step(s, action)
        window = jnp.concatenate([window[1:], s.obs[None]], axis=0)
        return EnvState(inner=(s, window, goal), obs=self._obs(window, goal), reward=s.reward,
                        terminated=s.terminated, info=s.info)


def test_ppo_behaviour_2_keeps_slice_1_and_decoder_1_bit_identical():
    cfg = _cfg(query="per_slice")  # every sample updates the newest slice's EMA in this mode
    net = StridePolicy(cfg, 2)
    ppo_cfg = PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=2, total_env_steps=8 * 8 * 3,
                        episode_length=20, learning_rate=3e-3, updates_per_chunk=3)
    ppo = make_train(ppo_cfg, WindowPointEnv(), network=net)
    s0 = ppo.init(jax.random.PRNGKey(0))  # eager: cheaper to run op by op than to compile once here
    s1, m = ppo.chunk(s0, 3)
    assert np.isfinite(_np(m["policy_loss"])).all() and (_np(m["aux/commitment"]) > 0).all()
    p0, p1 = s0.params, s1.params

    def same(a, b):
        return all(np.array_equal(_np(x), _np(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))

    assert same(p0["slots"]["slot_0"], p1["slots"]["slot_0"])  # D_1 and all of slot 0 frozen
    assert same(p0["slots"]["slot_2"], p1["slots"]["slot_2"])
    for name in ("state", "task", "proj", "composer", "decoder", "critic"):
        assert not same(p0["slots"]["slot_1"][name], p1["slots"]["slot_1"][name]), name
    cb0, cb1 = codebook_from_params(p0["codebook"], cfg), codebook_from_params(p1["codebook"], cfg)
    sid = _np(cb0.slice_id)
    for name in ("codes", "ema_count", "ema_sum"):
        np.testing.assert_array_equal(_np(getattr(cb1, name))[sid != 1], _np(getattr(cb0, name))[sid != 1])
    assert not np.array_equal(_np(cb1.codes)[sid == 1], _np(cb0.codes)[sid == 1])
    # per_slice: each of 3 updates x 64 samples selects one code in each of the 2 live slices
    assert int(_np(cb1.usage).sum()) == 3 * 64 * 2
    np.testing.assert_allclose(_np(m["net/newest_slice_frac"]), 1.0)


def test_fused_gru_equals_flax_gru_cell():
    """FusedGRU is flax's GRUCell run over the window from h = 0, with the gate kernels side by side."""
    import flax.linen as nn

    from jaxprior.stride.policy import FusedGRU

    d, hw, t = 7, 5, 4
    xs = jax.random.normal(jax.random.PRNGKey(0), (3, t, d))
    fused = FusedGRU(hw).init(jax.random.PRNGKey(1), xs)["params"]
    # random biases too, so the placement of every parameter is checked
    fused = {**fused, "input_bias": jax.random.normal(jax.random.PRNGKey(2), (3 * hw,)),
             "hidden_bias": jax.random.normal(jax.random.PRNGKey(3), (hw,))}
    wi, bi, wh = fused["input_kernel"], fused["input_bias"], fused["hidden_kernel"]
    g = lambda a, j: a[..., j * hw:(j + 1) * hw]  # noqa: E731
    cell = {"ir": {"kernel": g(wi, 0), "bias": g(bi, 0)}, "iz": {"kernel": g(wi, 1), "bias": g(bi, 1)},
            "in": {"kernel": g(wi, 2), "bias": g(bi, 2)}, "hr": {"kernel": g(wh, 0)}, "hz": {"kernel": g(wh, 1)},
            "hn": {"kernel": g(wh, 2), "bias": fused["hidden_bias"]}}
    h_ref, _ = nn.RNN(nn.GRUCell(hw), return_carry=True).apply({"params": {"cell": cell}}, xs)
    h = FusedGRU(hw).apply({"params": fused}, xs)
    np.testing.assert_allclose(np.asarray(h), np.asarray(h_ref), rtol=1e-5, atol=1e-6)
    # initial distribution: each recurrent gate block orthogonal, zero biases
    p0 = FusedGRU(hw).init(jax.random.PRNGKey(4), xs)["params"]
    for j in range(3):
        blk = np.asarray(g(p0["hidden_kernel"], j))
        np.testing.assert_allclose(blk.T @ blk, np.eye(hw), atol=1e-5)
    assert not np.any(np.asarray(p0["input_bias"])) and not np.any(np.asarray(p0["hidden_bias"]))
