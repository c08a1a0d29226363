"""Codeword surgery on STRIDE policy checkpoints (jaxprior/stride/surgery.py, thesis §4.6.3)."""

import hashlib
import pathlib

import jax
import numpy as np
import pytest

from jaxprior.core import rl
from jaxprior.core.checkpoint import Checkpointer
from jaxprior.stride import surgery
from jaxprior.stride.policy import StrideConfig, StridePolicy, codebook_from_params

CFG = StrideConfig(frame_size=3, goal_size=3, action_size=2, window_frames=2, gru_width=8, state_hidden=(8,),
                   state_latent=8, task_hidden=(8,), task_latent=8, codeword_dim=8, codes_per_behaviour=4,
                   max_behaviours=3, composer_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,))


def _digest(d: pathlib.Path) -> dict:
    return {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("surgery")
    key = jax.random.PRNGKey(0)
    obs = jax.random.normal(jax.random.PRNGKey(1), (2048, CFG.observation_size))
    p1 = StridePolicy(CFG, 1).init(key, CFG.observation_size)
    params = StridePolicy(CFG, 1).grow(p1, jax.random.PRNGKey(2), obs[:64])
    stats = rl.running_stats_update(rl.running_stats_init((CFG.observation_size,)), obs)
    src = surgery.save_policy(root / "in", params, stats, CFG, 2, step=5, behaviours=["Run", "Walk"])
    return root, src, obs


def _codes(ck, obs, k=None):
    _, tr = surgery.trace_records(ck, obs, behaviour=k)
    return tr["code"]


def test_disable_never_selected_and_input_untouched(setup):
    root, src, obs = setup
    before = _digest(src)
    ck = surgery.load_policy(src)
    codes = _codes(ck, obs)
    top = int(np.bincount(codes).argmax())
    assert (codes == top).sum() > 0
    out = surgery.apply_surgery(src, root / "disabled", disable=[top])
    new = surgery.load_policy(out)
    assert not bool(np.asarray(new.codebook().enabled)[top])
    for k in (1, 2):  # neither behaviour can select it, over 2048 random observations
        assert top not in set(_codes(new, obs, k).tolist())
    assert _digest(src) == before
    assert new.metadata["surgery"][-1]["disable"] == [top]


def test_rename_shows_in_trace_and_travels_with_dir(setup):
    root, src, obs = setup
    ck = surgery.load_policy(src)
    code = int(_codes(ck, obs[:1])[0])
    out = surgery.apply_surgery(src, root / "renamed", rename=[(code, "turn right")])
    assert (out / surgery.NAMES_FILE).exists()
    recs, _ = surgery.trace_records(surgery.load_policy(out), obs[:1])
    assert recs[0]["code_name"] == "turn right"
    recs0, _ = surgery.trace_records(ck, obs[:1])
    assert recs0[0]["code_name"] != "turn right" and recs0[0]["code_name"].split("/")[0] in ("Run", "Walk")


def test_swap_keeps_actions_and_swaps_indices(setup):
    root, src, obs = setup
    ck = surgery.load_policy(src)
    sid = np.asarray(ck.codebook().slice_id)
    a, b = [int(i) for i in np.nonzero(sid == 0)[0][:2]]
    ck2 = surgery.rename_codes(ck, [(a, "alpha")])
    new = surgery.swap_codes(ck2, a, b)
    nobs = rl.normalize(ck.obs_stats, obs)
    out0 = ck.policy.apply(ck.params, nobs)
    out1 = new.policy.apply(new.params, nobs)
    np.testing.assert_array_equal(np.asarray(out0.dist.loc), np.asarray(out1.dist.loc))
    np.testing.assert_array_equal(np.asarray(out0.dist.scale), np.asarray(out1.dist.scale))
    c0, c1 = _codes(ck, obs), _codes(new, obs)
    perm = np.arange(sid.shape[0]); perm[a], perm[b] = b, a
    np.testing.assert_array_equal(perm[c0], c1)
    assert new.names == {b: "alpha"}
    np.testing.assert_array_equal(np.asarray(new.codebook().codes)[b], np.asarray(ck.codebook().codes)[a])
    written = surgery.apply_surgery(src, root / "swapped", swap=[(a, b)])
    np.testing.assert_array_equal(_codes(surgery.load_policy(written), obs), c1)


def test_bad_inputs_rejected(setup):
    root, src, obs = setup
    before = _digest(src)
    cap = CFG.capacity
    for bad in (cap, -1, 2 * CFG.codes_per_behaviour):  # out of range, negative, an unallocated slice's row
        with pytest.raises(ValueError, match="unknown code id"):
            surgery.apply_surgery(src, root / f"bad{bad}", disable=[bad])
        assert not (root / f"bad{bad}").exists() or not any((root / f"bad{bad}").iterdir())
    with pytest.raises(ValueError, match="same slice"):
        surgery.apply_surgery(src, root / "badswap", swap=[(0, CFG.codes_per_behaviour)])
    with pytest.raises(ValueError, match="no selectable code"):
        surgery.apply_surgery(src, root / "alloff", disable=list(range(2 * CFG.codes_per_behaviour)))
    with pytest.raises(ValueError, match="new directory"):
        surgery.apply_surgery(src, src)
    with pytest.raises(FileExistsError, match="never overwrites"):
        surgery.apply_surgery(src, src.parent)
    with pytest.raises(FileNotFoundError, match="no STRIDE policy checkpoint"):
        surgery.load_policy(root / "missing")
    with Checkpointer(root / "other") as ck:
        ck.save(1, {"x": np.zeros(3, np.float32)}, metadata={"kind": "something-else"})
    with pytest.raises(ValueError, match="not a STRIDE policy checkpoint"):
        surgery.load_policy(root / "other")
    original = (src / surgery.NAMES_FILE).read_bytes()
    (src / surgery.NAMES_FILE).write_text("{not json")
    try:
        with pytest.raises(ValueError, match="corrupt code-name sidecar"):
            surgery.load_policy(src)
    finally:
        (src / surgery.NAMES_FILE).write_bytes(original)
    assert _digest(src) == before
