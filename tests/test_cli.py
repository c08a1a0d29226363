"""The command line: every command lists its verbs, bad config input is rejected in one line, a run works."""

import json
import os
import subprocess
import sys

import pytest

from jaxprior.cli import main


def _run(*args):
    return subprocess.run([sys.executable, "-m", "jaxprior.cli", *args], capture_output=True, text=True, timeout=300)


def test_chapter_commands_reject_a_bad_preset_in_one_line(capsys):
    proc = _run("dart", "train", "--preset", "huge")  # the installed entry point, as a shell runs it
    assert proc.returncode == 2
    assert "huge" in proc.stderr and "cpu" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert main(["stride", "train", "--preset", "huge"]) == 2
    err = capsys.readouterr().err
    assert "huge" in err and "cpu" in err, err


def test_a_reader_that_leaves_early_ends_the_command_quietly():
    """``jaxprior stride presets | head -1``: the closed pipe gives status 141 and no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "jaxprior.cli", "stride", "presets"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # before the command has imported anything, so its first write meets a closed pipe
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 141 and err == "", err


def test_unknown_key_and_bad_value_are_rejected(capsys):
    assert main(["ppo", "train", "ppo.learning_rat=1e-3"]) == 2
    err = capsys.readouterr().err
    assert "learning_rat" in err and "learning_rate" in err  # names the key and suggests the right one
    assert main(["ppo", "train", "ppo.num_envs=many"]) == 2
    err = capsys.readouterr().err
    assert "ppo.num_envs" in err and "many" in err and "int" in err
    assert main(["ppo", "train", "backend=warp"]) == 2
    err = capsys.readouterr().err
    assert "warp" in err and "generalized" in err and "mjx" in err
    assert main(["ppo", "train", "--preset", "huge"]) == 2
    assert "cpu" in capsys.readouterr().err
    assert main(["ppo", "train", "ppo.total_env_steps=100"]) == 2  # below one iteration: refused, not rounded up
    err = capsys.readouterr().err
    assert "total_env_steps = 100" in err and "2048" in err


def test_help_config_lists_documented_keys(capsys):
    assert main(["ppo", "train", "--help-config"]) == 0
    out = capsys.readouterr().out
    assert "ppo.learning_rate" in out and "Adam step size" in out


def test_every_preset_documents_every_field():
    import experiments
    from jaxprior.core.config import fields_without_doc

    for chapter in experiments.CHAPTERS:
        for name, factory in experiments.presets(chapter).items():
            assert fields_without_doc(experiments.get(chapter, name)) == [], (chapter, name)
            assert (factory.__doc__ or "").strip(), f"{chapter} preset {name!r} has no line for `presets` to show"


def test_train_command_end_to_end_and_resume(tmp_path, capsys):
    run_dir = tmp_path / "run"
    args = ["ppo", "train", "--run-dir", str(run_dir), "--no-progress", "--json",
            "ppo.num_envs=16", "ppo.rollout_length=16", "ppo.total_env_steps=2560", "ppo.updates_per_chunk=5",
            "ppo.num_minibatches=4", "ppo.eval_envs=2", "ppo.episode_length=100"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["updates"] == 10 and summary["env_steps"] == 2560
    for f in ("metrics.jsonl", "metrics.csv", "learning_curve.png", "summary.json"):
        assert (run_dir / f).stat().st_size > 0, f
    assert main(args) == 2  # the run exists: refusing to start over it without --resume
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0  # nothing left to do, but resuming a finished run is fine
    resumed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert resumed["updates_this_call"] == 0 and resumed["last"] == summary["last"]  # the run's last row, kept
    assert main(args[:-1] + ["ppo.episode_length=50", "--resume"]) == 2
    assert "episode_length" in capsys.readouterr().err
    assert main(args + ["--resume-step", "7"]) == 2  # implies --resume; no such checkpoint
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--resume-step 7" in err and "[5, 10]" in err, err
    shorter = [a for a in args if not a.startswith("ppo.total_env_steps=")] + ["ppo.total_env_steps=1280"]
    assert main(shorter + ["--resume"]) == 2  # a budget below what was done
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ppo.total_env_steps = 1280" in err and ">= 2560" in err, err
    assert json.loads((run_dir / "summary.json").read_text())["updates"] == 10  # refusals leave the run as it was


@pytest.mark.parametrize("command", [["reward", "train"], ["dart", "train", "--game", "Pong"], ["stride", "train"],
                                     ["stride", "adapt"]])
def test_every_train_verb_takes_resume_step(command, tmp_path, capsys):
    assert main(command + ["--run-dir", str(tmp_path / "new"), "--resume-step", "3", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("nothing to resume" in err or "--resume-step 3" in err), err


def test_metrics_command_is_wired(tmp_path, capsys):
    from jaxprior.eval.atari_scores import GAMES, HUMAN

    csv = tmp_path / "scores.csv"
    csv.write_text("game,seed,score\n" + "".join(f"{g},0,{HUMAN[g]}\n" for g in GAMES))
    assert main(["metrics", "atari", str(csv), "--json", "--reps", "50"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert abs(result["median"] - 1.0) < 1e-9 and result["superhuman"] == 26


def test_dart_random_baseline_is_wired(capsys):
    assert main(["dart", "random-baseline", "--game", "Pong", "--episodes", "1", "--max-frames", "400",
                 "--no-progress", "--json"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["game"] == "Pong" and result["episodes"] == 1 and len(result["returns"]) == 1
    assert result["mean_return"] == result["returns"][0] <= 0
    assert main(["dart", "random-baseline", "--game", "Pongg", "--episodes", "1"]) == 2


@pytest.mark.parametrize("command", ["ppo", "reward", "dart", "stride"])
def test_chapter_help_lists_every_verb_with_one_line(command, capsys):
    import importlib

    from jaxprior.cli import chapter_cli

    assert main([command, "--help"]) == 0
    out = capsys.readouterr().out
    verbs = chapter_cli(command).VERBS
    assert "presets" in verbs
    for verb, text in verbs.items():
        assert f"{verb} " in out and text[:40] in " ".join(out.split()), (verb, out)
    assert main([command, "presets"]) == 0
    assert "cpu" in capsys.readouterr().out


def test_reward_verbs(capsys):
    assert main(["reward", "fly"]) == 2
    assert "score" in capsys.readouterr().err


_CACHE_PROBE = """
import sys
first = sys.argv[1] == "jax-first"
if first:  # a Python caller that imported jax before the CLI: the config route, not the environment's
    import jax
from jaxprior import cli
path = cli.use_compile_cache()
import jax
import jax.numpy as jnp
events = []
jax.monitoring.register_event_listener(lambda name, **kw: events.append(name))
jax.jit(lambda x: jnp.tanh(x @ x.T).sum() + 3.0)(jnp.ones((8, 8))).block_until_ready()
print(path, events.count("/jax/compilation_cache/cache_hits"))
"""


def test_commands_keep_compiled_programs_in_a_persistent_cache(monkeypatch, tmp_path):
    """The CLI's persistent compilation cache really serves a second process: a program compiled by one process is
    a cache hit in the next (whether jax was imported before the CLI or not); `off` and a cache the user set are
    left alone."""

    def probe(order, **env):
        clean = {k: v for k, v in os.environ.items() if k not in ("JAX_COMPILATION_CACHE_DIR", "JAXPRIOR_COMPILE_CACHE")}
        clean.update(XDG_CACHE_HOME=str(tmp_path), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", **env)
        out = subprocess.run([sys.executable, "-c", _CACHE_PROBE, order], capture_output=True, text=True, env=clean,
                             timeout=120)
        assert out.returncode == 0, out.stderr
        path, hits = out.stdout.split()
        return path, int(hits)

    default = tmp_path / "jaxprior" / "xla"
    assert probe("cli-first") == (str(default), 0)  # the default place; an empty cache: compiled and stored
    stored = sorted(p.name for p in default.iterdir())
    assert stored
    # the next process (jax imported first, the cache named by JAXPRIOR_COMPILE_CACHE) loads instead of compiling
    path, hits = probe("jax-first", JAXPRIOR_COMPILE_CACHE=str(default))
    assert path == str(default) and hits >= 1
    assert sorted(p.name for p in default.iterdir()) == stored  # nothing new was compiled

    from jaxprior import cli

    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))  # the user's own (or the suite's): kept
    monkeypatch.delenv("JAXPRIOR_COMPILE_CACHE", raising=False)
    assert cli.use_compile_cache() == str(tmp_path / "mine")
    monkeypatch.setenv("JAXPRIOR_COMPILE_CACHE", "off")  # off: nothing set, whatever else is
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    assert cli.use_compile_cache() is None and "JAX_COMPILATION_CACHE_DIR" not in os.environ
