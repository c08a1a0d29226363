"""STRIDE continual curriculum on the pure-JAX StyleToyEnv (jaxprior/stride/curriculum.py, thesis §4.4.2-4.6)."""

import json

import jax
import numpy as np
import pytest

from jaxprior.core.ppo import PPOConfig
from jaxprior.stride import curriculum
from jaxprior.stride import experiment
from jaxprior.stride.amp import AMPConfig
from jaxprior.stride.policy import StrideConfig

CFG = curriculum.CurriculumConfig(
    behaviours=("Run", "Crouch-Walk"), methods=("stride",), env="toy", max_updates=4, success_window=2, min_updates=2,
    style_threshold=0.3, task_threshold=0.05, eval_envs=4, eval_steps=12, trace_steps=12, toy_window=2,
    ppo=PPOConfig(num_envs=8, rollout_length=8, num_minibatches=2, update_epochs=1, episode_length=16,
                  updates_per_chunk=2, policy_hidden=(16,), value_hidden=(16,)),
    amp=AMPConfig(hidden=(16,), batch_size=32, disc_steps=1, buffer_size=128),
    stride=StrideConfig(frame_size=3, goal_size=3, action_size=3, window_frames=2, gru_width=8, state_hidden=(8,),
                        state_latent=8, task_hidden=(8,), task_latent=8, codeword_dim=8, codes_per_behaviour=4,
                        max_behaviours=2, composer_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,)),
)


BARS = []  # the progress bars of the fixture's run (shown into a string buffer)


def _recording_progress(total, *, desc, disable=None, **kwargs):
    import io

    from jaxprior.core import reporting

    bar = reporting.progress(total, desc=desc, disable=False, file=io.StringIO(), **kwargs)
    BARS.append(bar)
    return bar


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cur")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(curriculum, "progress", _recording_progress)
        return out, experiment.train(CFG, out, show_progress=False)


def test_growth_frozen_slice_and_epochs(run):
    out, s = run
    res = s["results"]["stride"]
    assert [r["active_slices"] for r in res] == [1, 2]
    assert [r["active_codes"] for r in res] == [4, 8]
    fc = res[1]["frozen_check"]
    assert fc["ok"] and "slot_0" in fc["checked"] and "codebook/slice_0/codes" in fc["checked"]
    for r in res:
        if r["reached"]:  # met the test at an iteration >= min_updates; the run stopped at that chunk's end
            assert CFG.min_updates <= r["epochs_to_threshold"] <= r["updates"] <= CFG.max_updates, r
        else:  # censored: ran to the cap, which is what the speed-up table counts
            assert r["epochs_to_threshold"] == r["updates"] == CFG.max_updates, r
    # Independent check from the checkpoints on disk: slot 0 and slice 0 identical after behaviour 2.
    from jaxprior.stride import surgery

    p1 = surgery.load_policy(out / "stride" / "01_run" / "policy")
    p2 = surgery.load_policy(out / "stride" / "02_crouch_walk" / "policy")
    for a, b in zip(jax.tree.leaves(p1.params["slots"]["slot_0"]), jax.tree.leaves(p2.params["slots"]["slot_0"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    cb1, cb2 = p1.codebook(), p2.codebook()
    rows = np.asarray(cb1.slice_id) == 0
    np.testing.assert_array_equal(np.asarray(cb1.codes)[rows], np.asarray(cb2.codes)[rows])
    assert not any(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                   zip(jax.tree.leaves(p1.params["slots"]["slot_1"]["decoder"]), jax.tree.leaves(p2.params["slots"]["slot_1"]["decoder"])))
    # The forgetting table's STRIDE rows hold by construction (the frozen slot 1, its own normaliser and key): behaviour
    # 1 re-evaluated after behaviour 2 scores exactly as before. This fails if the table evaluated it with another
    # slot count, the current normaliser or another key; what is not guaranteed is the final-composer test below.
    f = [r for r in s["results"]["stride"][1]["forgetting"] if r["behaviour_index"] == 1][0]
    assert f["style"] == res[0]["final_style"] and f["task"] == res[0]["final_task"]


def test_every_behaviour_runs_through_the_final_policy_with_the_final_composer(run):
    """final_composer.csv: the forgetting STRIDE's design does not rule out, recomputed here from the checkpoints on
    disk (behaviour 2's params and normaliser, all slots, behaviour 1's discriminator, the key of its own figure)."""
    import csv

    from jaxprior.stride.policy import StridePolicy

    out, s = run
    rows, res = s["final_composer"], s["results"]["stride"]
    assert [r["behaviour"] for r in rows] == ["Run", "Crouch-Walk"]
    assert (rows[1]["final_style"], rows[1]["final_task"]) == (res[1]["final_style"], res[1]["final_task"])  # same policy
    setup = curriculum.CurriculumSetup(CFG)
    pol1, disc1 = curriculum._load_finished(setup, "stride", 0, "Run", out / "stride" / "01_run")
    pol2, _ = curriculum._load_finished(setup, "stride", 1, "Crouch-Walk", out / "stride" / "02_crouch_walk")
    ev, _ = setup.evaluate(None, StridePolicy(setup.stride_config, 2), setup.env("Run"), pol2["params"],
                           pol2["obs_stats"], disc1, jax.random.PRNGKey(CFG.seed + 77))
    assert (rows[0]["final_style"], rows[0]["final_task"]) == pytest.approx((ev["style"], ev["task"]), rel=1e-6)
    assert (rows[0]["own_style"], rows[0]["own_task"]) == (res[0]["final_style"], res[0]["final_task"])
    assert rows[0]["task_change"] == pytest.approx(rows[0]["final_task"] - rows[0]["own_task"])
    assert (rows[0]["final_style"], rows[0]["final_task"]) != (rows[0]["own_style"], rows[0]["own_task"])  # a new figure
    with open(out / "final_composer.csv", newline="") as fh:
        assert [r["behaviour"] for r in csv.DictReader(fh)] == ["Run", "Crouch-Walk"]
    text = (out / "report.md").read_text()
    assert "## Forgetting through the final policy (`final_composer.csv`)" in text and "**by construction**" in text


def test_reuse_matrix_and_outputs(run):
    out, s = run
    m = np.asarray(s["reuse"]["matrix"])
    np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-9)
    assert m[0, 1] == 0.0  # behaviour 1 cannot route through slice 2
    for name in ("speedup.csv", "forgetting.csv", "reuse_matrix.png", "skill_trace.csv", "usage_slices.csv", "summary.json"):
        assert (out / name).exists(), name
    import csv

    curves = list(csv.DictReader((out / "curves.csv").open()))
    res = s["results"]["stride"]
    for r in res:  # one row per PPO iteration of each behaviour, steps 1..updates
        steps = [int(c["step"]) for c in curves if c["behaviour"] == r["behaviour"]]
        assert steps == list(range(1, r["updates"] + 1)), (r["behaviour"], steps)
    assert (out / "curves.png").exists()
    usage = np.loadtxt(out / "usage_slices.csv", delimiter=",", skiprows=1, ndmin=2)
    assert usage[0, 2] == 0.0 and usage[-1, 2] > 0.0  # slice 2 is used only once it exists


def test_resume_skips_finished_and_refuses_without_flag(run):
    out, s = run
    with pytest.raises(FileExistsError, match="resume"):
        curriculum.run_curriculum(CFG, out, "stride", show_progress=False)
    again = curriculum.run_curriculum(CFG, out, "stride", resume=True, show_progress=False)
    assert [r["epochs_to_threshold"] for r in again["behaviours"]] == [r["epochs_to_threshold"] for r in s["results"]["stride"]]
    assert json.loads((out / "stride" / "02_crouch_walk" / "result.json").read_text())["frozen_check"]["ok"]


def test_success_step_rule():
    import dataclasses

    cfg = dataclasses.replace(CFG, min_updates=3, style_threshold=0.6)
    rows = [{"step": i + 1, "amp/style_reward": v, "amp/task_reward": 1.0} for i, v in enumerate([0.9, 0.9, 0.0, 0.7, 0.7])]
    assert curriculum.success_step(rows, cfg) == 5  # step 2 (mean 0.9) is before min_updates; 3, 4 below threshold
    assert curriculum.success_step(rows, dataclasses.replace(cfg, min_updates=0)) == 2
    assert curriculum.success_step(rows[:4], cfg) is None
    low_task = [{**r, "amp/task_reward": 0.0} for r in rows]
    assert curriculum.success_step(low_task, cfg) is None
    # from below: the untrained discriminator's high start does not count; the curve must dip under 0.6 first
    below = dataclasses.replace(cfg, min_updates=0, success_window=1, style_from_below=True)
    start_high = [{"step": i + 1, "amp/style_reward": v, "amp/task_reward": 1.0} for i, v in enumerate([0.9, 0.7, 0.2, 0.5, 0.8])]
    assert curriculum.success_step(start_high, dataclasses.replace(below, style_from_below=False)) == 1
    assert curriculum.success_step(start_high, below) == 5  # under 0.6 at step 3, back over it at step 5
    assert curriculum.success_step(start_high[:4], below) is None
    assert curriculum.success_step(start_high, dataclasses.replace(below, style_threshold=0.0)) == 1  # no style rule: off


def test_success_step_survival_rule():
    import dataclasses

    # episode_length cap 16 (CFG.ppo): survival 0.75 needs a trailing mean length >= 12.
    cfg = dataclasses.replace(CFG, min_updates=0, success_window=2, style_threshold=0.0, task_threshold=0.0,
                              survival_threshold=0.75)
    lengths = [4.0, 10.0, 13.0, 12.0, 16.0]
    rows = [{"step": i + 1, "amp/style_reward": 0.0, "amp/task_reward": 0.0, "episode_length": v}
            for i, v in enumerate(lengths)]
    assert curriculum.success_step(rows, cfg) == 4  # means 7, 11.5, 12.5 -> first >= 12 ends at step 4
    assert curriculum.success_step(rows, dataclasses.replace(cfg, survival_threshold=0.0)) == 2  # off: first full window
    assert curriculum.success_step(rows, dataclasses.replace(cfg, survival_threshold=1.0)) is None  # best mean is 14
    no_len = [{k: v for k, v in r.items() if k != "episode_length"} for r in rows]
    assert curriculum.success_step(no_len, cfg) is None  # a missing metric never passes


def test_progress_bar_counts_what_ran_and_says_where_the_threshold_was_met(run):
    out, s = run
    res = s["results"]["stride"]
    (bar,) = BARS
    assert bar.total == 2 * CFG.max_updates and bar.desc == "stride: 2 behaviours, each until success or 4 updates"
    assert sum(r["updates"] for r in res) < 2 * CFG.max_updates  # a behaviour stopped early (the case in question)
    assert bar.n == sum(r["updates"] for r in res)  # no jump to the cap when a behaviour meets the threshold early
    last = res[-1]
    expected = (f"Crouch-Walk: threshold met at update {last['epochs_to_threshold']}" if last["reached"] else
                f"Crouch-Walk: threshold not met by the cap ({last['updates']} updates)")
    assert bar.postfix == expected


def test_resumed_experiment_writes_the_same_outputs(run, tmp_path):
    import shutil

    out, s = run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for name in ("skill_trace.csv", "skill_trace.png", "speedup.csv", "reuse.json", "summary.json"):
        (copy / name).unlink()
    again = experiment.train(CFG, copy, resume=True, show_progress=False)
    assert (copy / "skill_trace.png").stat().st_size > 0
    for f in sorted(out.glob("*.csv")) + [out / "reuse.json"]:
        assert (copy / f.name).read_bytes() == f.read_bytes(), f.name
    assert again["trace_segments"] == s["trace_segments"]


def _md_row(cells):
    """A table row as the report prints it: integers/booleans as written, other numbers to 4 significant digits."""
    import re

    def fmt(v):
        if v == "":
            return "—"
        if re.fullmatch(r"-?\d+|True|False", v):
            return v
        try:
            return f"{float(v):.4g}"
        except ValueError:  # text: a behaviour or method name
            return v

    return "| " + " | ".join(fmt(v) for v in cells) + " |"


def test_report_names_behaviours_tables_figures_and_deviations(run):
    import csv

    out, s = run
    text = (out / "report.md").read_text()
    lines = text.splitlines()
    for r in s["results"]["stride"]:
        assert f"| stride | {r['behaviour']} | {r['updates']} | {r['epochs_to_threshold']} | {r['reached']} |" in lines
    for name in ("speedup.csv", "forgetting.csv"):
        rows = list(csv.reader((out / name).open()))
        assert "| " + " | ".join(rows[0]) + " |" in lines, name
        for row in rows[1:]:
            assert _md_row(row) in lines, (name, row)
    assert "Geometric mean" not in text  # STRIDE alone: no baseline to divide by
    reuse = json.loads((out / "reuse.json").read_text())
    rows = list(csv.reader((out / "reuse_matrix.csv").open()))
    for row, g, a in zip(rows[1:], reuse["gini_existing"], reuse["gini_all_columns"]):
        assert _md_row(row + [repr(g), repr(a)]) in lines, row
    for fig in ("speedup.png", "reuse_matrix_earlier.png", "skill_trace.png", "curves.png"):
        assert f"]({fig})" in text, fig
    assert "## Deviations from the thesis" in text
    assert "**Markov state encoder.**" in text and "LAFAN1" in text and "(`jaxprior.stride.curriculum`)" in text


def test_speedup_geometric_mean_skips_the_root_and_counts_censored_ratios(tmp_path):
    from jaxprior.stride.report import speedup_geomeans

    path = tmp_path / "speedup.csv"
    path.write_text("index,behaviour,speedup_vs_amp_scratch,censored_vs_amp_scratch,speedup_vs_finetune,censored_vs_finetune\n"
                    "1,Run,0.5,False,0.25,False\n2,Walk,2.0,False,1.0,True\n3,Limp-Walk,8.0,True,0.5,False\n")
    geo = speedup_geomeans(path)
    assert geo["amp_scratch"] == pytest.approx({"geomean": 4.0, "n": 2, "censored": 1})
    assert geo["finetune"] == pytest.approx({"geomean": 0.5 ** 0.5, "n": 2, "censored": 1})


def test_release_frees_a_finished_behaviours_stride_ppo_and_keeps_the_shared_baseline():
    import gc
    import weakref

    setup = curriculum.CurriculumSetup(CFG)
    first = setup.ppo("stride", 0, "Run")
    assert setup.ppo("stride", 0, "Run") is first  # cached while the behaviour trains
    gone = weakref.ref(first)
    setup.release("stride", 0, "Run")
    del first
    gc.collect()
    assert gone() is None  # nothing in the setup holds it (nor its compiled programs) any more
    mlp = setup.ppo("amp_scratch", 0, "Run")
    setup.release("amp_scratch", 0, "Run")
    assert setup.ppo("amp_scratch", 1, "Crouch-Walk") is mlp  # one env for all: the baselines share one PPO
