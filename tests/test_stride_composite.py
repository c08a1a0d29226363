"""Composite Motion baseline (jaxprior/stride/composite.py; Xu et al. 2023a) and its Table 4.2 row."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxprior.core import config as cfglib
from jaxprior.stride import adaptation
from jaxprior.stride import composite
from jaxprior.stride.amp import AMPConfig
from jaxprior.stride.motion.amp_obs import AMP_FEATURE_SIZE, ReferenceSampler

from test_stride_adaptation import CFG as ADAPT_CFG

CM_CFG = dataclasses.replace(ADAPT_CFG, methods=("composite_motion",),  # one part: half the compiled hook
                             composite=composite.CompositeConfig(parts=("lower",), part_weights=(0.5,)))


def _sampler(frames: int, size: int, seed: int = 0) -> ReferenceSampler:
    w = np.random.default_rng(seed).normal(size=(40, frames * size)).astype(np.float32)
    return ReferenceSampler(windows=jnp.asarray(w), clip_start=jnp.asarray([0], jnp.int32),
                            clip_count=jnp.asarray([40], jnp.int32), n=frames, names=("reference",))


def test_humanoid_parts_partition_the_amp_features():
    cols = sorted(composite.HUMANOID_PARTS["upper"] + composite.HUMANOID_PARTS["lower"])
    assert cols == list(range(AMP_FEATURE_SIZE))
    assert 0 in composite.HUMANOID_PARTS["lower"]  # root height goes with the legs
    two = composite.part_columns("humanoid", "upper", 2)
    np.testing.assert_array_equal(two, np.r_[composite.HUMANOID_PARTS["upper"], np.add(composite.HUMANOID_PARTS["upper"], 62)])


def test_each_part_discriminator_sees_only_its_features():
    ref = _sampler(2, AMP_FEATURE_SIZE)
    hook = composite.CompositeHook({"upper": ref, "lower": ref}, "humanoid", AMPConfig(hidden=(8,), buffer_size=8),
                            composite.CompositeConfig())
    state = jax.jit(hook.init)(jax.random.PRNGKey(0))
    logits = jax.jit(hook.part_logits)  # one compile for every call below
    x = np.random.default_rng(1).normal(size=(5, 2 * AMP_FEATURE_SIZE)).astype(np.float32)
    base = logits(state, x)
    for i, part in enumerate(hook.config.parts):
        inside = composite.part_columns("humanoid", part, 2)
        outside = np.setdiff1d(np.arange(x.shape[-1]), inside)
        shifted = x.copy()
        shifted[:, outside] += 3.0
        moved = logits(state, shifted)
        np.testing.assert_array_equal(np.asarray(moved[i]), np.asarray(base[i]))  # blind outside its part
        shifted = x.copy()
        shifted[:, inside] += 3.0
        changed = logits(state, shifted)
        assert np.all(np.asarray(changed[i]) != np.asarray(base[i]))  # ... and not blind inside it
        other = 1 - i
        assert np.all(np.asarray(moved[other]) != np.asarray(base[other]))


def test_objectives_and_the_advantage_combination():
    # hand-made advantages of K = 3 objectives over (T=2, N=2): per objective standardised, then weighted
    adv = np.array([[[1.0, 10.0, 0.0], [3.0, 30.0, 0.5]], [[5.0, 50.0, 1.0], [7.0, 70.0, 1.5]]], np.float32)
    w = (0.25, 0.25, 0.5)
    combined, info = composite.combine_advantages(adv, w)
    flat = adv.reshape(-1, 3)
    mu, sd = flat.mean(0), flat.std(0)  # population std
    np.testing.assert_allclose(info["mean"], mu, rtol=1e-6)
    np.testing.assert_allclose(info["std"], sd, rtol=1e-6)
    np.testing.assert_allclose(info["effective_weights"], np.asarray(w) / (sd + 1e-8), rtol=1e-6)
    np.testing.assert_allclose(combined, (((adv - mu) / sd) * np.asarray(w)).sum(-1), rtol=1e-5, atol=1e-6)
    # the adaptive rule: an objective whose advantages are 10x larger gets a 10x smaller weight on its raw
    # advantage, so it contributes the same (objectives 0 and 1 are that pair here)
    np.testing.assert_allclose(info["effective_weights"][0], 10 * info["effective_weights"][1], rtol=1e-5)
    # the weights of the config: normalised to sum 1, parts first, then the task
    c = composite.CompositeConfig(part_weights=(1.0, 3.0), task_weight=4.0)
    assert c.weights == (0.125, 0.375, 0.5) and c.objective_names == ("upper", "lower", "task")


def test_cooperative_policy_freezes_its_meta_policy():
    meta = composite.CompositePolicy(3, 3, depth=0, policy_hidden=(8,), value_hidden=(8,))
    coop = dataclasses.replace(meta, depth=1)
    obs = jnp.ones((4, 5))

    @jax.jit
    def run(key):
        p0 = meta.init(key, 5)
        p1 = meta.grow(p0, jax.random.fold_in(key, 1), 5)
        out0, out1 = meta.apply(p0, obs), coop.apply(p1, obs)
        coop_loc = jnp.split(coop._coop.apply(p1["actor"]["coop"], obs), 3, -1)[0]
        return p1, out0.value, out1.value, out0.dist.loc, out1.dist.loc, coop.blend_weights(p1, obs), coop_loc

    p1, v0, v1, loc0, loc1, w, coop_loc = run(jax.random.PRNGKey(0))
    assert jax.tree.structure(p1) == jax.tree.structure(jax.eval_shape(lambda k: coop.init(k, 5), jax.random.PRNGKey(2)))
    mask = coop.trainable_mask(p1)
    assert not any(jax.tree.leaves(mask["actor"]["meta"])) and all(jax.tree.leaves(mask["actor"]["coop"]))
    assert v1.shape == (4, 3)  # one value head per objective, the critic copied
    np.testing.assert_array_equal(v1, v0)
    # mean = (1 - w) meta + w coop: the cooperative mean starts near 0, so the blend starts near the meta's
    np.testing.assert_allclose(loc1, (1 - w) * loc0 + w * coop_loc, rtol=1e-5, atol=1e-7)
    assert np.all(np.abs(np.asarray(w) - 0.1) < 0.01)


def test_bad_composite_config_values_give_one_line(capsys):
    from jaxprior.cli import main

    for arg, words in (("composite.part_weights=0.5", ["part_weights", "one weight per part"]),
                       ("composite.parts=upper,hands", ["parts", "hands"]),
                       ("composite.references=Walk", ["references", "one behaviour per part"]),
                       ("composite.references=Walk,Moonwalk", ["references", "Moonwalk"]),
                       ("methods=stride,dancing", ["methods", "dancing"])):
        assert main(["stride", "adapt", "--preset", "cpu", arg, "--run-dir", "/nonexistent/x"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and all(w in err[0] for w in words), (arg, err)


@pytest.fixture(scope="module")
def cm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("adapt_cm")
    return out, adaptation.run_adaptation(CM_CFG, out, targets=("Walk",), show_progress=False)


def test_table_4_2_row_of_composite_motion(cm_run):
    out, s = cm_run
    rows = s["rows"]
    assert [r["task"] for r in rows] == ["Aim + Run", "Aim + Walk"]
    # each row's epochs are where that run's own logged curves first pass the success test (the cap if never)
    from jaxprior.core.reporting import read_metrics
    from jaxprior.stride import curriculum

    acfg = adaptation.adaptation_config(CM_CFG)
    for r, run in zip(rows, ("base/composite_motion/01_run", "to_walk/composite_motion/02_walk")):
        step = curriculum.success_step(read_metrics(out / run / "metrics.jsonl"), acfg)
        assert (r["composite_motion_epochs"], r["composite_motion_reached"]) == (
            (step, True) if step is not None else (acfg.max_updates, False)), (run, r)
    assert "| Aim + Walk | Run |" in adaptation.format_table(rows) and "composite_motion epochs" in adaptation.format_table(rows)
    text = (out / "report.md").read_text()
    assert "not implemented" not in text and "Composite Motion" in text and "Both parts imitate" in text
    # the PPO ran the hook's multi-objective update on one GAE per objective: the objectives' advantages (the part's
    # style reward, the task reward) differ in spread at every iteration (the rule ω_k/σ_k itself is
    # test_objectives_and_the_advantage_combination's)
    metrics = [json.loads(line) for line in (out / "to_walk" / "composite_motion" / "02_walk" / "metrics.jsonl").open()]
    names = CM_CFG.composite.objective_names
    assert len(names) == 2
    for m in metrics:
        std = [m[f"amp/adv_std_{name}"] for name in names]
        assert min(std) > 0 and abs(std[0] - std[1]) > 1e-3 * max(std), (m["step"], std)
        assert {"amp/style_reward", "amp/task_reward", "amp/style_reward_lower", "amp/lower/accuracy"} <= set(m)


def test_adapted_policy_keeps_the_base_as_frozen_meta(cm_run):
    from jaxprior.core import rl
    from jaxprior.core.checkpoint import Checkpointer
    from jaxprior.stride import curriculum

    out, _ = cm_run
    setup = curriculum.CurriculumSetup(adaptation.adaptation_config(CM_CFG))
    size = setup.env("Run").observation_size

    def restore(path, depth):
        net = setup.composite_policy(depth)
        target = {"params": jax.eval_shape(lambda k: net.init(k, size), jax.random.PRNGKey(0)),
                  "obs_stats": jax.eval_shape(lambda: rl.running_stats_init((size,)))}
        with Checkpointer(path, create=False) as ck:
            tree, _ = ck.restore(target)
        return tree

    base = restore(out / "base" / "composite_motion" / "01_run" / "policy", 0)
    adapted = restore(out / "to_walk" / "composite_motion" / "02_walk" / "policy", 1)
    for x, y in zip(jax.tree.leaves(base["params"]["actor"]), jax.tree.leaves(adapted["params"]["actor"]["meta"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
