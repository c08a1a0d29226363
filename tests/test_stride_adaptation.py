"""Table 4.2 base-policy adaptation (jaxprior/stride/adaptation.py) on the pure-JAX StyleToyEnv."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from jaxprior.core import config as cfglib
from jaxprior.core.ppo import PPOConfig
from jaxprior.stride import adaptation
from jaxprior.stride import curriculum
from jaxprior.stride import surgery
from jaxprior.stride.amp import AMPConfig
from jaxprior.stride.policy import StrideConfig

CFG = curriculum.CurriculumConfig(
    behaviours=("Run",), methods=("stride",), env="toy", max_updates=4, success_window=2, min_updates=2,
    style_threshold=0.3, task_threshold=0.05, eval_envs=4, eval_steps=12, trace_steps=12, toy_window=2,
    ppo=PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=1, episode_length=16,
                  updates_per_chunk=2, policy_hidden=(16,), value_hidden=(16,)),
    amp=AMPConfig(hidden=(16,), batch_size=32, disc_steps=1, buffer_size=128, normalizer="running"),
    stride=StrideConfig(frame_size=3, goal_size=3, action_size=3, window_frames=2, gru_width=8, state_hidden=(8,),
                        state_latent=8, task_hidden=(8,), task_latent=8, codeword_dim=8, codes_per_behaviour=4,
                        max_behaviours=1, composer_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,)),
)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("adapt")
    return out, adaptation.run_adaptation(CFG, out, show_progress=False)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_table_rows_and_outputs(run):
    out, s = run
    rows = s["rows"]
    assert [r["task"] for r in rows] == ["Aim + Run", "Aim + Crouch", "Aim + Walk"]
    assert [r["base_policy"] for r in rows] == ["", "Run", "Run"]
    for r in rows:
        assert r["stride_floored"] == (r["stride_reached"] and r["stride_epochs"] <= CFG.min_updates)
    for name in ("table42.csv", "table42.json", "adaptation_curves.png"):
        assert (out / name).exists(), name
    md = adaptation.format_table(rows)
    assert md.count("\n") == 4 and "Aim + Crouch" in md


def test_report_holds_table_4_2_and_the_deviations(run):
    import csv

    out, s = run
    text = (out / "report.md").read_text()
    lines = text.splitlines()
    assert "Base behaviour Run trained once per method (stride), then adapted separately to Crouch-Walk, Walk" in text
    for line in adaptation.format_table(s["rows"]).splitlines():  # the >N / ≤N table
        assert line in lines, line
    def fmt(v):  # as the report prints a cell: integers/booleans as written, numbers to 4 significant digits
        if v == "":
            return "—"
        if v in ("True", "False") or v.lstrip("-").isdigit():
            return v
        try:
            return f"{float(v):.4g}"
        except ValueError:
            return v

    for row in list(csv.reader((out / "table42.csv").open()))[1:]:
        assert "| " + " | ".join(fmt(v) for v in row) + " |" in lines, row
    assert "](adaptation_curves.png)" in text and "Composite Motion" in text and "**Markov state encoder.**" in text


def test_speedup_rule():
    def res(epochs, reached):
        return {"epochs_to_threshold": epochs, "reached": reached}

    base = {"stride": res(10, True), "amp_scratch": res(20, True)}
    tgt = {"Walk": {"stride": res(4, True), "amp_scratch": res(12, True)},
           "Crouch-Walk": {"stride": res(8, True), "amp_scratch": res(30, False)}}
    rows = adaptation.adaptation_table(base, tgt, "Run", ("Walk", "Crouch-Walk"))
    assert [r["speedup_vs_amp_scratch"] for r in rows] == [2.0, 3.0, 3.75]
    assert [r["censored_vs_amp_scratch"] for r in rows] == [False, False, True]
    assert ">30" in adaptation.format_table(rows) and "| Aim + Walk | Run | 4 | 12 |" in adaptation.format_table(rows)
    rows = adaptation.adaptation_table(base, tgt, "Run", ("Walk", "Crouch-Walk"), min_updates=4)
    assert [r["stride_floored"] for r in rows] == [False, True, False]
    assert "| Aim + Walk | Run | ≤4 | 12 |" in adaptation.format_table(rows)


def test_branches_share_the_frozen_base(run):
    out, s = run
    base = surgery.load_policy(out / "base" / "stride" / "01_run" / "policy")
    for t in ("crouch_walk", "walk"):
        assert s["frozen_check"]["Crouch-Walk" if t == "crouch_walk" else "Walk"]["ok"]
        # the base was copied into the branch, not retrained
        a = json.loads((out / "base" / "stride" / "01_run" / "result.json").read_text())
        b = json.loads((out / f"to_{t}" / "stride" / "01_run" / "result.json").read_text())
        assert a == b
        adapted = surgery.load_policy(out / f"to_{t}" / "stride" / f"02_{t}" / "policy")
        assert adapted.behaviour == 2
        for x, y in zip(_leaves(base.params["slots"]["slot_0"]), _leaves(adapted.params["slots"]["slot_0"])):
            np.testing.assert_array_equal(x, y)
        rows = np.asarray(base.codebook().slice_id) == 0
        np.testing.assert_array_equal(np.asarray(base.codebook().codes)[rows], np.asarray(adapted.codebook().codes)[rows])
    # the two targets learnt different new slices from the same base
    w = [_leaves(surgery.load_policy(out / f"to_{t}" / "stride" / f"02_{t}" / "policy").params["slots"]["slot_1"])
         for t in ("crouch_walk", "walk")]
    assert any(not np.array_equal(x, y) for x, y in zip(*w))


def test_resume_and_refusal(run):
    out, s = run
    with pytest.raises(FileExistsError, match="resume"):
        adaptation.run_adaptation(CFG, out, show_progress=False)
    again = adaptation.run_adaptation(CFG, out, resume=True, show_progress=False)
    assert again["rows"] == s["rows"]
    with pytest.raises(ValueError, match="max_updates"):  # finished runs are never reused under another config
        adaptation.run_adaptation(dataclasses.replace(CFG, max_updates=5), out, resume=True, show_progress=False)
    # a half-finished run (no table yet) is refused too without resume
    (out / "table42.json").unlink()
    with pytest.raises(FileExistsError, match="resume"):
        adaptation.run_adaptation(CFG, out, show_progress=False)


def test_adaptation_config_checks():
    hum = adaptation.adaptation_config(curriculum.CurriculumConfig(behaviours=("Run",)))
    assert hum.task_env.task == "heading_aim" and hum.behaviours == ("Run", "Crouch-Walk")
    loc = dataclasses.replace(curriculum.CurriculumConfig(behaviours=("Run",)),
                              task_env=dataclasses.replace(curriculum.CurriculumConfig().task_env, task="location_aim"))
    assert adaptation.adaptation_config(loc).task_env.task == "location_aim"
    with pytest.raises(cfglib.ConfigError, match="base"):
        adaptation.adaptation_config(CFG, base="Walk", targets=("Walk",))
    with pytest.raises(ValueError, match="unknown behaviour"):
        adaptation.adaptation_config(CFG, targets=("Moonwalk",))
