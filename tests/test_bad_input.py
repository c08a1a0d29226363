"""Issue #15 "Bad input": every verb of ``jaxprior`` refuses a bad input the same way.

One table of cases, each a command line of :func:`jaxprior.cli.main` run in-process in a fresh directory (also the
working directory, so a default path such as ``runs/reward/prior.npz`` lands there too). Every case asserts the
error path of :func:`jaxprior.core.commands.run_verb`:

* the documented exit status (2 for a bad input);
* stderr is exactly one non-empty line, starting with the verb's name (``jaxprior ppo train: ...``), with no
  traceback, naming the offending key / path / value and what was expected (the case's ``words``);
* nothing on disk changed: every file and directory under the case's directory is byte-identical afterwards and
  none was added (``before == after`` of :func:`snapshot`).

Wrong or damaged files are written byte by byte (empty, binary, truncated copies, a directory where a file is
expected, a file where a run directory is expected); checkpoints come from the library's own writer
(:class:`jaxprior.core.checkpoint.Checkpointer`, :func:`jaxprior.stride.surgery.save_policy`) and are then
damaged. No case trains or compiles a trainer.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import shutil
from typing import Callable, Sequence

import jax
import numpy as np
import pytest

import experiments
from jaxprior.cli import main
from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import Checkpointer

# ----------------------------------------------------------------------------------------------------
# The directory snapshot and the checks every case makes
# ----------------------------------------------------------------------------------------------------


def snapshot(root: pathlib.Path) -> dict[str, str]:
    """``{relative path: sha256 of the bytes, or "dir"}`` of everything under ``root``."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@dataclasses.dataclass(frozen=True)
class Case:
    """``argv(root) -> list`` after ``setup(root)``; ``words`` must all be in the one stderr line."""

    id: str
    argv: Callable[[pathlib.Path], Sequence[str]]
    words: Callable[[pathlib.Path], Sequence[str]] | Sequence[str]
    setup: Callable[[pathlib.Path], None] = lambda root: None
    status: int = 2
    #: ``"module:name"`` entries the case must refuse without calling (e.g. the chapter's pipeline, which builds
    #: and compiles the trainer): each is replaced by a function that fails the test when called.
    before: Sequence[str] = ()


def _prog(argv: Sequence[str]) -> str:
    """The verb's name that opens its error line: ``jaxprior ppo train``, ``jaxprior metrics``."""
    from jaxprior.cli import chapter_cli

    if argv[0] not in experiments.CHAPTERS or argv[1] not in chapter_cli(argv[0]).VERBS:
        return f"jaxprior {argv[0]}"
    return f"jaxprior {argv[0]} {argv[1]}"


def run_case(case: Case, root: pathlib.Path, capsys, monkeypatch) -> str:
    root.mkdir(parents=True, exist_ok=True)
    case.setup(root)
    for target in case.before:
        module, name = target.split(":")

        def called(*args, _target=target, **kwargs):
            raise AssertionError(f"{case.id}: {_target} was called; the input should be refused before it")

        monkeypatch.setattr(f"{module}.{name}", called)
    monkeypatch.chdir(root)
    before = snapshot(root)
    argv = [str(a) for a in case.argv(root)]
    capsys.readouterr()
    status = main(argv)
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert status == case.status, (status, err)
    assert len(lines) == 1 and lines[0].strip(), err
    line = lines[0]
    assert "Traceback" not in err and line.startswith(_prog(argv) + ": "), line
    words = case.words(root) if callable(case.words) else case.words
    for w in words:
        assert str(w) in line, (w, line)
    after = snapshot(root)
    assert after == before, {k: (before.get(k), after.get(k)) for k in set(before) | set(after)
                             if before.get(k) != after.get(k)}
    return line


# ----------------------------------------------------------------------------------------------------
# Inputs: fake files and checkpoints written with the library's own writers
# ----------------------------------------------------------------------------------------------------

BINARY = b"\x80\x81\xfe\xff binary\x00\x01"


def write(path: pathlib.Path, data: bytes | str) -> pathlib.Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return path


def truncate(path: pathlib.Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: max(1, int(len(data) * keep))])


def config_of(chapter: str, preset: str = "cpu", *overrides: str) -> dict:
    return cfglib.to_dict(cfglib.override(experiments.get(chapter, preset), list(overrides)))


def reward_run_config(*overrides: str) -> dict:
    """The ``config.json`` a ``reward train`` run writes: the cpu preset with its physics engine resolved
    (:func:`jaxprior.envs.cphysics.resolve`, as :func:`jaxprior.reward.experiment.run` does)."""
    from jaxprior.envs import cphysics

    return config_of("reward", "cpu", *overrides, f"physics={cphysics.resolve('auto')}")


def save_checkpoint(directory: pathlib.Path, state, metadata: dict, step: int = 5) -> pathlib.Path:
    with Checkpointer(directory) as ckpt:
        return ckpt.save(step, state, metadata=metadata)


def toy_run(root: pathlib.Path, config: dict, name: str = "run", step: int = 5) -> pathlib.Path:
    """A run directory holding one checkpoint (a tiny state) whose metadata carries ``config``."""
    save_checkpoint(root / name / "checkpoints", {"x": np.arange(3, dtype=np.float32)}, {"config": config}, step)
    return root / name


def meta_file(step_dir: pathlib.Path) -> pathlib.Path:
    """The JSON file of a checkpoint step's metadata item."""
    files = [p for p in (step_dir / "meta").rglob("*") if p.is_file()]
    assert files, list(step_dir.rglob("*"))
    return max(files, key=lambda p: p.stat().st_size)


def damage_arrays(written: pathlib.Path, step: str, to: pathlib.Path) -> pathlib.Path:
    """Move the checkpoint directory ``written`` to ``to`` with every data file of step ``step``'s array store
    (``state/**/d/*``; orbax may keep a merged copy of a process's files) overwritten by garbage.

    ``to`` must be a path this process has not read or written: tensorstore caches file contents by path within
    a process (as ``tests/test_checkpoint.py`` notes), so a damaged file at the path it wrote would still read as
    the cached, undamaged bytes."""
    files = [p for p in (written / step / "state").rglob("*") if p.is_file() and p.parent.name == "d"]
    assert files
    for f in files:
        f.write_bytes(np.random.default_rng(0).integers(0, 256, f.stat().st_size, dtype=np.uint8).tobytes())
    shutil.copytree(written, to)
    shutil.rmtree(written)
    return to


def damaged_run(root: pathlib.Path, config: dict, at: str = "run/checkpoints") -> pathlib.Path:
    """``root/at`` holding checkpoint 5 (metadata with ``config``) whose array data files are garbage; returns
    ``root/run``."""
    written = root / "written" / "checkpoints"
    save_checkpoint(written, {"x": np.arange(4096, dtype=np.float32)}, {"config": config, "env_steps": 5}, 5)
    damage_arrays(written, "5", root / at)
    (root / "written").rmdir()
    return root / "run"


_POLICY: dict = {}


def stride_config():
    """A small STRIDE policy (the sizes of ``tests/test_stride_surgery.py``)."""
    from jaxprior.stride.policy import StrideConfig

    return StrideConfig(frame_size=3, goal_size=3, action_size=2, window_frames=2, gru_width=8, state_hidden=(8,),
                        state_latent=8, task_hidden=(8,), task_latent=8, codeword_dim=8, codes_per_behaviour=4,
                        max_behaviours=3, composer_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,))


def policy_checkpoint(root: pathlib.Path, name: str = "policy") -> pathlib.Path:
    """A STRIDE ``policy/`` checkpoint of two behaviours (its writer :func:`save_policy`), parameters all zero."""
    from jaxprior.core import rl
    from jaxprior.stride.policy import StridePolicy
    from jaxprior.stride.surgery import save_policy

    if "params" not in _POLICY:
        config = stride_config()
        policy = StridePolicy(config, 2)
        # zeros of the parameter shapes (jax.eval_shape: nothing is computed or compiled)
        shapes = jax.eval_shape(lambda key: policy.init(key, config.observation_size), jax.random.PRNGKey(0))
        _POLICY.update(config=config, params=jax.tree.map(lambda a: np.zeros(a.shape, a.dtype), shapes),
                       stats=rl.running_stats_init((config.observation_size,)))
    return save_policy(root / name, _POLICY["params"], _POLICY["stats"], _POLICY["config"], 2,
                       behaviours=["run", "walk"])


def policy_metadata() -> dict:
    """The metadata :func:`save_policy` writes for :func:`policy_checkpoint`'s policy (its kind, config, slots)."""
    from jaxprior.stride.surgery import POLICY_KIND

    return {"kind": POLICY_KIND, "stride": cfglib.to_dict(stride_config()), "behaviour": 2, "behaviours": ["run", "walk"]}


def session_and_prior(root: pathlib.Path) -> pathlib.Path:
    """``ds/``: a small synthetic session dataset (:func:`write_synthetic_dataset`); returns one session."""
    from synthetic_operators import write_synthetic_dataset

    ds = write_synthetic_dataset(root / "ds", n_expert=1, n_novice=1, steps=(60, 60), seed=0)
    return ds[ds.expert_ids[0]].path


def scores_csv(root: pathlib.Path, text: str | bytes) -> pathlib.Path:
    return write(root / "scores.csv", text)


def _valid_scores() -> str:
    from jaxprior.eval.atari_scores import GAMES, HUMAN

    return "game,seed,score\n" + "".join(f"{g},0,{HUMAN[g]}\n" for g in GAMES)


# ----------------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------------

# Each train verb (its argv head) shares the config and run-directory cases below.
TRAIN_VERBS = {
    "ppo": ["ppo", "train"],
    "reward": ["reward", "train"],
    "dart": ["dart", "train", "--game", "Pong"],
    "stride": ["stride", "train"],
    "stride-adapt": ["stride", "adapt"],
}


def _config_cases(name: str, head: list[str]) -> list[Case]:
    key = {"ppo": "ppo.learning_rate", "reward": "prior_epochs", "dart": "epochs", "stride": "ppo.learning_rate",
           "stride-adapt": "ppo.learning_rate"}[name]
    typo = key[:-1]
    rd = lambda r: ["--run-dir", r / "run", "--no-progress"]  # noqa: E731
    return [
        Case(f"{name}-unknown-key", lambda r: [*head, *rd(r), f"{typo}=1"], [typo, key]),
        Case(f"{name}-bad-value", lambda r: [*head, *rd(r), f"{key}=many"], [key, "many"]),
        Case(f"{name}-override-without-equals", lambda r: [*head, *rd(r), key], [key, "key=value"]),
        Case(f"{name}-empty-key", lambda r: [*head, *rd(r), "=3"], ["=3", "key=value"]),
        Case(f"{name}-unknown-preset", lambda r: [*head, *rd(r), "--preset", "huge"], ["huge", "cpu"]),
        Case(f"{name}-set-unknown-key", lambda r: [*head, *rd(r), "--set", "nosuchkey=1"], ["nosuchkey"]),
        Case(f"{name}-more-devices-than-visible", lambda r: [*head, *rd(r), "num_devices=4096"],
             ["num_devices = 4096", "expected 1 on the CPU" if name == "reward" else "expected 0 (all devices) or 1.."]),
    ]


def _run_dir_cases(name: str, head: list[str], chapter: str, started: Callable[[pathlib.Path], None]) -> list[Case]:
    """``started(root)`` makes ``root/run`` a started run of this verb."""
    rd = lambda r, *more: [*head, "--run-dir", r / "run", "--no-progress", *more]  # noqa: E731
    return [
        Case(f"{name}-run-dir-is-a-file", lambda r: rd(r), lambda r: [r / "run", "file", "directory"],
             setup=lambda r: write(r / "run", "a file, not a run\n")),
        Case(f"{name}-run-dir-is-a-binary-file-resume", lambda r: rd(r, "--resume"), lambda r: [r / "run", "file"],
             setup=lambda r: write(r / "run", BINARY)),
        Case(f"{name}-started-run-without-resume", lambda r: rd(r), ["--resume"], setup=started),
        # a new run never writes among files it did not make: another command's run, or any other file
        Case(f"{name}-run-dir-holds-another-commands-run", lambda r: rd(r), ["already holds", "another --run-dir"],
             setup=_stride_started if name == "ppo" else _ppo_started),
        Case(f"{name}-run-dir-holds-other-files", lambda r: rd(r), ["notes.txt", "another --run-dir"],
             setup=lambda r: write(r / "run" / "notes.txt", "mine\n")),
        Case(f"{name}-resume-missing-run-dir", lambda r: rd(r, "--resume"), ["nothing to resume"]),
        Case(f"{name}-resume-empty-run-dir", lambda r: rd(r, "--resume"), ["nothing to resume"],
             setup=lambda r: (r / "run").mkdir()),
        Case(f"{name}-resume-step-missing", lambda r: rd(r, "--resume-step", "7"), ["7"], setup=started),
        Case(f"{name}-resume-step-not-an-int", lambda r: rd(r, "--resume-step", "seven"), ["--resume-step", "seven", "int"]),
    ]


def _ppo_started(r: pathlib.Path) -> None:
    toy_run(r, config_of("ppo"))


def _dart_started(r: pathlib.Path) -> None:
    toy_run(r, config_of("dart", "cpu", "game=Pong"))


def _reward_started(r: pathlib.Path) -> None:
    write(r / "run" / "config.json", json.dumps(config_of("reward"), indent=2) + "\n")
    toy_run(r / "run" / "ppo" / "task", config_of("ppo"), name="seed0")


def _stride_started(r: pathlib.Path) -> None:
    """Method ``stride`` mid-way through its first behaviour (``<method>/01_run/checkpoints``)."""
    toy_run(r / "run" / "stride", config_of("ppo"), name="01_run")


def _adapt_started(r: pathlib.Path) -> None:
    write(r / "run" / "adaptation_config.json", "{}\n")
    toy_run(r / "run" / "base" / "stride", config_of("ppo"), name="01_run")


CASES: list[Case] = []
for _name, _head in TRAIN_VERBS.items():
    CASES += _config_cases(_name, _head)
CASES += _run_dir_cases("ppo", TRAIN_VERBS["ppo"], "ppo", _ppo_started)
CASES += _run_dir_cases("dart", TRAIN_VERBS["dart"], "dart", _dart_started)
CASES += _run_dir_cases("reward", TRAIN_VERBS["reward"], "reward", _reward_started)
CASES += _run_dir_cases("stride", TRAIN_VERBS["stride"], "stride", _stride_started)
CASES += _run_dir_cases("stride-adapt", TRAIN_VERBS["stride-adapt"], "stride", _adapt_started)

_PPO = TRAIN_VERBS["ppo"]
CASES += [
    Case("ppo-budget-below-one-iteration", lambda r: [*_PPO, "--run-dir", r / "run", "ppo.total_env_steps=100"],
         ["total_env_steps = 100", "2048"]),
    Case("ppo-bad-choice", lambda r: [*_PPO, "--run-dir", r / "run", "backend=warp"], ["warp", "generalized", "mjx"]),
    Case("ppo-metrics-without-checkpoint", lambda r: [*_PPO, "--run-dir", r / "run", "--no-progress"],
         ["metrics.jsonl", "another --run-dir"], setup=lambda r: write(r / "run" / "metrics.jsonl", '{"step": 1}\n')),
    Case("ppo-resume-other-config", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress",
                                               "ppo.learning_rate=0.25"],
         ["ppo.learning_rate: saved 0.5, requested 0.25", "another config"],
         setup=lambda r: toy_run(r, config_of("ppo", "cpu", "ppo.learning_rate=0.5"))),
    Case("ppo-resume-other-seed", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress", "seed=1"],
         ["seed: saved 0, requested 1", "another config"], setup=lambda r: toy_run(r, config_of("ppo"))),
    Case("ppo-resume-budget-shrinks", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress",
                                                 "ppo.total_env_steps=4096"],
         ["ppo.total_env_steps = 4096", ">= 999999"],
         setup=lambda r: save_checkpoint(r / "run" / "checkpoints", {"x": np.zeros(2)},
                                         {"config": config_of("ppo"), "env_steps": 999999})),
    Case("ppo-resume-dart-checkpoint", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress"],
         ["holds a run of `jaxprior dart train`", "another command", "another --run-dir"],
         setup=lambda r: toy_run(r, config_of("dart", "cpu", "game=Pong"))),
    Case("ppo-resume-truncated-metadata", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "checkpoints" / "5", "corrupted"],
         setup=lambda r: truncate(meta_file(toy_run(r, config_of("ppo")) / "checkpoints" / "5"))),
    Case("ppo-resume-binary-metadata", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "checkpoints" / "5", "corrupted"],
         setup=lambda r: write(meta_file(toy_run(r, config_of("ppo")) / "checkpoints" / "5"), BINARY)),
    Case("ppo-resume-damaged-arrays", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "checkpoints" / "5", "corrupted", "the only checkpoint", "nothing to resume from"],
         setup=lambda r: damaged_run(r, config_of("ppo"))),
    Case("ppo-resume-checkpoints-is-a-file", lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "checkpoints", "not a directory"],
         setup=lambda r: write(r / "run" / "checkpoints", BINARY)),
]

# A damaged checkpoint array of a chapter's run is refused before the chapter's pipeline (which builds and
# compiles its trainer) is called.
_DAMAGED = {
    "dart": ("run/checkpoints", "jaxprior.dart.experiment:train"),
    "reward": ("run/ppo/task/seed0/checkpoints", "jaxprior.reward.experiment:run"),
    "stride": ("run/stride/01_run/policy", "jaxprior.stride.experiment:train"),
    "stride-adapt": ("run/base/stride/01_run/checkpoints", "jaxprior.stride.experiment:adapt"),
}


def _damaged_started(name: str, r: pathlib.Path) -> None:
    at = _DAMAGED[name][0]
    if name == "reward":
        write(r / "run" / "config.json", json.dumps(config_of("reward"), indent=2) + "\n")
    if name == "stride":
        toy_run(r / "run" / "stride", config_of("ppo"), name="01_run")
    if name == "stride-adapt":
        write(r / "run" / "adaptation_config.json", "{}\n")
    damaged_run(r, config_of("dart", "cpu", "game=Pong") if name == "dart" else config_of("ppo"), at=at)


for _name, (_at, _entry) in _DAMAGED.items():
    CASES.append(Case(f"{_name}-resume-damaged-arrays",
                      lambda r, _n=_name: [*TRAIN_VERBS[_n], "--run-dir", r / "run", "--resume", "--no-progress"],
                      lambda r, _at=_at: [r / _at / "5", "corrupted"],
                      setup=lambda r, _n=_name: _damaged_started(_n, r), before=(_entry,)))

_REWARD = TRAIN_VERBS["reward"]
CASES += [
    Case("reward-resume-other-config", lambda r: [*_REWARD, "--run-dir", r / "run", "--resume", "--no-progress",
                                                  "prior_epochs=78"],
         ["prior_epochs: saved 77, requested 78", "another config"],
         setup=lambda r: write(r / "run" / "config.json", json.dumps(reward_run_config("prior_epochs=77")))),
    Case("reward-resume-binary-config", lambda r: [*_REWARD, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "config.json"], setup=lambda r: write(r / "run" / "config.json", BINARY)),
    Case("reward-resume-empty-config", lambda r: [*_REWARD, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "config.json", "JSON"], setup=lambda r: write(r / "run" / "config.json", b"")),
    Case("reward-resume-truncated-config", lambda r: [*_REWARD, "--run-dir", r / "run", "--resume", "--no-progress"],
         lambda r: [r / "run" / "config.json", "JSON"],
         setup=lambda r: write(r / "run" / "config.json", json.dumps(config_of("reward"))[:40])),
    Case("reward-binary-dataset-index", lambda r: [*_REWARD, "--run-dir", r / "run", "--no-progress"],
         lambda r: [r / "run" / "dataset" / "index.csv", "UTF-8"],
         setup=lambda r: write(r / "run" / "dataset" / "index.csv", BINARY)),
    Case("reward-goal-bonus-priors-without-bonus", lambda r: [*_REWARD, "--run-dir", r / "run", "--no-progress",
                                                               "goal_bonus_priors=true"],
         ["goal_bonus_priors=true", "needs goal_bonus > 0"]),
]

_MD = ["reward", "make-dataset"]
CASES += [
    Case("make-dataset-out-is-a-file", lambda r: [*_MD, "--out", r / "f"], lambda r: [r / "f", "is a file", "directory"],
         setup=lambda r: write(r / "f", "x")),
    Case("make-dataset-out-holds-files", lambda r: [*_MD, "--out", r / "ds"], lambda r: [r / "ds", "--force"],
         setup=lambda r: write(r / "ds" / "index.csv", "kept\n")),
    Case("make-dataset-operators-zero", lambda r: [*_MD, "--out", r / "ds", "--operators", "0"], ["--operators", ">= 1"]),
    Case("make-dataset-operators-not-int", lambda r: [*_MD, "--out", r / "ds", "--operators", "many"],
         ["--operators", "many", "int"]),
    Case("make-dataset-max-steps-out-of-range", lambda r: [*_MD, "--out", r / "ds", "--max-steps", "10"],
         ["--max-steps", "48", "2000", "10"]),
    Case("make-dataset-out-missing", lambda r: _MD, ["--out", "required"]),
]

_FIT = ["reward", "fit-priors", "--no-progress"]
CASES += [
    Case("fit-priors-dataset-missing", lambda r: [*_FIT, "--dataset", r / "none", "--out", r / "out"],
         lambda r: [r / "none", "index.csv", "make-dataset"]),
    Case("fit-priors-dataset-index-binary", lambda r: [*_FIT, "--dataset", r / "ds", "--out", r / "out"],
         lambda r: [r / "ds" / "index.csv", "UTF-8"], setup=lambda r: write(r / "ds" / "index.csv", BINARY)),
    Case("fit-priors-too-few-experts", lambda r: [*_FIT, "--dataset", r / "ds", "--out", r / "out"],
         lambda r: [r / "ds", "1 expert sessions", "n_train_experts=5"], setup=session_and_prior),
    Case("fit-priors-out-is-a-file", lambda r: [*_FIT, "--dataset", r / "ds", "--out", r / "f"],
         lambda r: [r / "f", "is a file"], setup=lambda r: (session_and_prior(r), write(r / "f", "x"))),
    Case("fit-priors-out-holds-a-prior", lambda r: [*_FIT, "--dataset", r / "ds", "--out", r / "out"],
         lambda r: [r / "out", "prior.npz", "--force"],
         setup=lambda r: (session_and_prior(r), write(r / "out" / "prior.npz", "kept"))),
    Case("fit-priors-unknown-key", lambda r: [*_FIT, "--dataset", r / "ds", "prior_epoch=3"], ["prior_epoch", "prior_epochs"],
         setup=session_and_prior),
    Case("fit-priors-bad-aggregate", lambda r: [*_FIT, "--dataset", r / "ds", "score_aggregate=median"],
         ["score_aggregate", "median", "total"], setup=session_and_prior),
]

_SCORE = ["reward", "score"]


def _session(r: pathlib.Path) -> pathlib.Path:
    """The session file :func:`session_and_prior` wrote (``setup`` runs before ``argv``)."""
    return next((p for p in sorted((r / "ds").glob("*.csv")) if p.name != "index.csv"), r / "ds" / "none.csv")


def _score(r, session, prior=None):
    return [*_SCORE, session, "--prior", prior if prior is not None else r / "prior.npz", "--plot", r / "out.png"]


def _valid_session_then(make_prior: Callable[[pathlib.Path], None]) -> Callable[[pathlib.Path], None]:
    return lambda r: (session_and_prior(r), make_prior(r))


CASES += [
    Case("score-session-missing", lambda r: _score(r, r / "nope.csv"), lambda r: [r / "nope.csv", "not found"]),
    Case("score-session-empty", lambda r: _score(r, r / "s.csv"), lambda r: [r / "s.csv", "empty", "header"],
         setup=lambda r: write(r / "s.csv", b"")),
    Case("score-session-binary", lambda r: _score(r, r / "s.csv"), lambda r: [r / "s.csv", "UTF-8"],
         setup=lambda r: write(r / "s.csv", BINARY)),
    Case("score-session-truncated", lambda r: _score(r, r / "s.csv"), lambda r: [r / "s.csv"],
         setup=lambda r: write(r / "s.csv", session_and_prior(r).read_bytes()[:1500])),
    Case("score-session-missing-column", lambda r: _score(r, r / "s.csv"), lambda r: [r / "s.csv", "missing", "columns"],
         setup=lambda r: write(r / "s.csv", "step,time_s\n0,0\n")),
    Case("score-session-is-a-directory", lambda r: _score(r, r / "d.csv"), lambda r: [r / "d.csv", "directory", "CSV"],
         setup=lambda r: (r / "d.csv").mkdir()),
    Case("score-prior-missing", lambda r: _score(r, _session(r), r / "nope.npz"), lambda r: [r / "nope.npz", "not found"],
         setup=lambda r: session_and_prior(r)),
    Case("score-default-prior-missing", lambda r: [*_SCORE, _session(r), "--plot", r / "out.png"],
         ["runs/reward/prior.npz", "not found"], setup=lambda r: session_and_prior(r)),
    Case("score-prior-empty", lambda r: _score(r, _session(r)), lambda r: [r / "prior.npz"],
         setup=_valid_session_then(lambda r: write(r / "prior.npz", b""))),
    Case("score-prior-binary", lambda r: _score(r, _session(r)), lambda r: [r / "prior.npz", "corrupt"],
         setup=_valid_session_then(lambda r: write(r / "prior.npz", BINARY))),
    Case("score-prior-wrong-kind", lambda r: _score(r, _session(r)), lambda r: [r / "prior.npz", "was not written by jaxprior"],
         setup=_valid_session_then(lambda r: np.savez(r / "prior.npz", x=np.zeros(3)))),
    Case("score-plot-exists", lambda r: [*_SCORE, _session(r), "--prior", r / "prior.npz", "--plot", r / "mine.png"],
         lambda r: [r / "mine.png", "--force"],
         setup=lambda r: (session_and_prior(r), write(r / "mine.png", b"\x89PNG kept"))),
    Case("score-feedback-dir-is-a-file", lambda r: [*_SCORE, _session(r), "--prior", r / "prior.npz"],
         lambda r: [r / "feedback", "directory"], setup=lambda r: (session_and_prior(r), write(r / "feedback", "kept\n"))),
    Case("score-prior-is-a-directory", lambda r: _score(r, _session(r)), lambda r: [r / "prior.npz", "directory", "file"],
         setup=_valid_session_then(lambda r: (r / "prior.npz").mkdir())),
]

_ATT = ["dart", "attention"]
CASES += [
    Case("attention-missing-dir", lambda r: [*_ATT, r / "nope"], lambda r: [r / "nope", "checkpoint"]),
    Case("attention-empty-dir", lambda r: [*_ATT, r / "run"], lambda r: [r / "run", "checkpoint"],
         setup=lambda r: (r / "run").mkdir()),
    Case("attention-a-file", lambda r: [*_ATT, r / "run"], lambda r: [r / "run", "directory"],
         setup=lambda r: write(r / "run", BINARY)),
    Case("attention-ppo-checkpoint", lambda r: [*_ATT, r / "run"], lambda r: [r / "run", "DART"],
         setup=_ppo_started),
    Case("attention-policy-checkpoint", lambda r: [*_ATT, r / "policy"], lambda r: [r / "policy", "DART"],
         setup=lambda r: policy_checkpoint(r)),
    Case("attention-truncated-metadata", lambda r: [*_ATT, r / "run"], lambda r: [r / "run", "corrupted"],
         setup=lambda r: truncate(meta_file(toy_run(r, config_of("dart", "cpu", "game=Pong")) / "checkpoints" / "5"))),
    Case("attention-png-exists", lambda r: [*_ATT, r / "run"], lambda r: [r / "run" / "attention.png", "--force"],
         setup=lambda r: (_dart_started(r), write(r / "run" / "attention.png", b"\x89PNG kept"))),
    Case("attention-out-exists", lambda r: [*_ATT, r / "run", "--out", r / "a.png"], lambda r: [r / "a.png", "--force"],
         setup=lambda r: (_dart_started(r), write(r / "a.png", b"\x89PNG kept"))),
    Case("attention-states-zero", lambda r: [*_ATT, r / "run", "--states", "0"], ["states", ">= 1"],
         setup=_dart_started),
]

_RB = ["dart", "random-baseline"]
CASES += [
    Case("random-baseline-unknown-game", lambda r: [*_RB, "--game", "Pongg", "--episodes", "1"], ["Pongg", "Pong"]),
    Case("random-baseline-episodes-zero", lambda r: [*_RB, "--game", "Pong", "--episodes", "0"], ["--episodes", ">= 1"]),
    Case("random-baseline-episodes-not-int", lambda r: [*_RB, "--game", "Pong", "--episodes", "x"],
         ["--episodes", "'x'", "int"]),
]

_SURG = ["stride", "surgery"]
_TRACE = ["stride", "trace"]
CASES += [
    Case("surgery-missing-checkpoint", lambda r: [*_SURG, r / "nope", "--out", r / "new"], lambda r: [r / "nope"]),
    Case("surgery-checkpoint-is-a-file", lambda r: [*_SURG, r / "f", "--out", r / "new"], lambda r: [r / "f", "directory"],
         setup=lambda r: write(r / "f", BINARY)),
    Case("surgery-empty-checkpoint-dir", lambda r: [*_SURG, r / "policy", "--out", r / "new"],
         lambda r: [r / "policy", "no checkpoint"], setup=lambda r: (r / "policy").mkdir()),
    Case("surgery-ppo-checkpoint", lambda r: [*_SURG, r / "run" / "checkpoints", "--out", r / "new"],
         lambda r: [r / "run" / "checkpoints", "not a STRIDE policy checkpoint"], setup=_ppo_started),
    Case("surgery-truncated-metadata", lambda r: [*_SURG, r / "policy", "--out", r / "new"],
         lambda r: [r / "policy", "corrupted"], setup=lambda r: truncate(meta_file(policy_checkpoint(r) / "0"))),
    Case("surgery-damaged-arrays", lambda r: [*_SURG, r / "policy", "--out", r / "new"],
         lambda r: [r / "policy", "corrupted"], setup=lambda r: damage_arrays(policy_checkpoint(r, "written"), "0", r / "policy")),
    Case("surgery-binary-code-names", lambda r: [*_SURG, r / "policy", "--out", r / "new"],
         lambda r: [r / "policy" / "code_names.json"],
         setup=lambda r: write(policy_checkpoint(r) / "code_names.json", BINARY)),
    Case("surgery-out-not-empty", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--disable", "0"],
         lambda r: [r / "new", "not empty"],
         setup=lambda r: (policy_checkpoint(r), write(r / "new" / "keep.txt", "kept\n"))),
    Case("surgery-out-is-a-file", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--disable", "0"],
         lambda r: [r / "new", "is a file", "directory"], setup=lambda r: (policy_checkpoint(r), write(r / "new", "kept\n"))),
    Case("surgery-out-inside-input", lambda r: [*_SURG, r / "policy", "--out", r / "policy" / "x"],
         lambda r: [r / "policy", "outside"], setup=lambda r: policy_checkpoint(r)),
    Case("surgery-input-with-interrupted-save", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--disable", "999"],
         ["999", "unknown code id"],  # reading the input leaves its leftover "<step>.orbax-checkpoint-tmp" alone
         setup=lambda r: shutil.copytree(policy_checkpoint(r) / "0", r / "policy" / "1.orbax-checkpoint-tmp")),
    Case("surgery-policy-of-another-architecture", lambda r: [*_SURG, r / "policy", "--out", r / "new"],
         lambda r: [r / "policy" / "0", "does not match"],
         setup=lambda r: save_checkpoint(r / "policy", {"params": {"x": np.zeros(3)}, "obs_stats": {"mean": np.zeros(3)}},
                                         policy_metadata(), 0)),
    Case("surgery-unknown-code", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--disable", "999"],
         ["999", "unknown code id"], setup=lambda r: policy_checkpoint(r)),
    Case("surgery-rename-not-int", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--rename", "x", "name"],
         ["--rename", "integer"], setup=lambda r: policy_checkpoint(r)),
    Case("surgery-swap-not-int", lambda r: [*_SURG, r / "policy", "--out", r / "new", "--swap", "1", "b"],
         ["--swap", "'b'", "int"], setup=lambda r: policy_checkpoint(r)),
    Case("trace-missing-checkpoint", lambda r: [*_TRACE, r / "nope", "--behaviour", "1"], lambda r: [r / "nope"]),
    Case("trace-dart-checkpoint", lambda r: [*_TRACE, r / "run" / "checkpoints", "--behaviour", "1"],
         ["not a STRIDE policy checkpoint"], setup=_dart_started),
    Case("trace-behaviour-out-of-range", lambda r: [*_TRACE, r / "policy", "--behaviour", "3"], ["--behaviour", "[1, 2]", "3"],
         setup=lambda r: policy_checkpoint(r)),
    Case("trace-behaviour-missing", lambda r: [*_TRACE, r / "policy"], ["--behaviour", "required"],
         setup=lambda r: policy_checkpoint(r)),
    Case("trace-csv-exists", lambda r: [*_TRACE, r / "policy", "--behaviour", "1"],
         lambda r: [r / "skill_trace_b1.csv", "--force"],
         setup=lambda r: (policy_checkpoint(r), write(r / "skill_trace_b1.csv", "kept\n"))),
    Case("trace-png-of-out-exists", lambda r: [*_TRACE, r / "policy", "--behaviour", "1", "--out", r / "t.csv"],
         lambda r: [r / "t.png", "--force"], setup=lambda r: (policy_checkpoint(r), write(r / "t.png", "kept\n"))),
    Case("trace-without-curriculum", lambda r: [*_TRACE, r / "policy", "--behaviour", "1"], ["curriculum"],
         setup=lambda r: policy_checkpoint(r)),
    Case("stride-train-order-out-of-choices", lambda r: ["stride", "train", "--run-dir", r / "run", "--order", "3"],
         ["--order", "3", "1", "2"]),
    Case("stride-adapt-unknown-target", lambda r: ["stride", "adapt", "--run-dir", r / "run", "--targets", "fly"],
         ["fly"]),
]

_MET = ["metrics", "atari"]
CASES += [
    Case("metrics-missing-file", lambda r: [*_MET, r / "nope.csv"], lambda r: [r / "nope.csv", "no such file", "game, seed, score"]),
    Case("metrics-empty-file", lambda r: [*_MET, r / "scores.csv"], lambda r: [r / "scores.csv", "empty", "header"],
         setup=lambda r: scores_csv(r, b"")),
    Case("metrics-binary-file", lambda r: [*_MET, r / "scores.csv"], lambda r: [r / "scores.csv", "UTF-8"],
         setup=lambda r: scores_csv(r, BINARY)),
    Case("metrics-truncated-file", lambda r: [*_MET, r / "scores.csv"], lambda r: [r / "scores.csv", "fields"],
         setup=lambda r: scores_csv(r, _valid_scores().split("\nBoxing,0,")[0] + "\nBoxing,0")),
    Case("metrics-directory", lambda r: [*_MET, r / "scores.csv"], lambda r: [r / "scores.csv", "directory", "CSV file"],
         setup=lambda r: (r / "scores.csv").mkdir()),
    Case("metrics-missing-column", lambda r: [*_MET, r / "scores.csv"], ["missing column", "'score'"],
         setup=lambda r: scores_csv(r, "game,seed\nPong,0\n")),
    Case("metrics-unknown-game", lambda r: [*_MET, r / "scores.csv"], ["Pongg", "Pong"],
         setup=lambda r: scores_csv(r, "game,seed,score\nPongg,0,1\n")),
    Case("metrics-score-not-a-number", lambda r: [*_MET, r / "scores.csv"], ["'score'", "number", "lots"],
         setup=lambda r: scores_csv(r, "game,seed,score\nPong,0,lots\n")),
    Case("metrics-reps-zero", lambda r: [*_MET, r / "scores.csv", "--reps", "0"], ["--reps", "positive"],
         setup=lambda r: scores_csv(r, _valid_scores())),
    Case("metrics-unknown-suite", lambda r: ["metrics", "mujoco", r / "scores.csv"], ["mujoco", "atari"],
         setup=lambda r: scores_csv(r, _valid_scores())),
    Case("metrics-out-plot-exists", lambda r: [*_MET, r / "scores.csv", "--reps", "5", "--out", r / "plots"],
         lambda r: [r / "plots" / "aggregates.png", "--force"],
         setup=lambda r: (scores_csv(r, _valid_scores()), write(r / "plots" / "aggregates.png", b"\x89PNG kept"))),
    Case("metrics-out-below-a-file", lambda r: [*_MET, r / "scores.csv", "--reps", "5", "--out", r / "plots" / "sub"],
         lambda r: [r / "plots" / "sub", "not a directory"],
         setup=lambda r: (scores_csv(r, _valid_scores()), write(r / "plots", "kept\n"))),
    Case("metrics-out-is-a-file", lambda r: [*_MET, r / "scores.csv", "--reps", "5", "--out", r / "plots"],
         lambda r: [r / "plots", "directory"],
         setup=lambda r: (scores_csv(r, _valid_scores()), write(r / "plots", "kept\n"))),
]

CASES += [
    Case("demo-out-is-a-file", lambda r: ["demo", "--out", r / "report"], lambda r: [r / "report", "directory"],
         setup=lambda r: write(r / "report", "kept\n")),
    Case("ppo-unknown-verb", lambda r: ["ppo", "fly"], ["fly", "train"]),
    Case("reward-unknown-verb", lambda r: ["reward", "fly"], ["fly", "score"]),
    Case("dart-unknown-verb", lambda r: ["dart", "fly"], ["fly", "attention"]),
    Case("stride-unknown-verb", lambda r: ["stride", "fly"], ["fly", "surgery"]),
    # the MJX excavator PPO deadlocks on 2 virtual CPU devices: refused before anything is written or built
    Case("reward-several-cpu-devices", lambda r: ["reward", "train", "--run-dir", r / "run", "--no-progress",
                                                   "num_devices=2"],
         ["num_devices = 2", "expected 1 on the CPU", "deadlocks"], before=("jaxprior.reward.experiment:open_experiment",)),
    # reward sweep: a missing, a non-JSON and a wrong-shaped spec, an unknown preset, a run dir that is a file
    Case("reward-sweep-missing-spec", lambda r: ["reward", "sweep", r / "spec.json", "--run-dir", r / "sweep"],
         lambda r: [r / "spec.json", "not found", "expected a JSON file"], before=("jaxprior.reward.sweep:run_sweep",)),
    Case("reward-sweep-binary-spec", lambda r: ["reward", "sweep", r / "spec.json", "--run-dir", r / "sweep"],
         ["not valid JSON"], setup=lambda r: write(r / "spec.json", bytes(range(256))),
         before=("jaxprior.reward.sweep:run_sweep",)),
    Case("reward-sweep-cells-not-lists", lambda r: ["reward", "sweep", r / "spec.json", "--run-dir", r / "sweep"],
         ["cell a", "key=value"], setup=lambda r: write(r / "spec.json", '{"preset": "demo", "cells": {"a": 3}}'),
         before=("jaxprior.reward.sweep:run_sweep",)),
    Case("reward-sweep-unknown-preset", lambda r: ["reward", "sweep", r / "spec.json", "--run-dir", r / "sweep", "--list"],
         ["cell a", "'nope'", "expected one of"],
         setup=lambda r: write(r / "spec.json", '{"preset": "nope", "cells": {"a": ["seed=1"]}}')),
    Case("reward-sweep-run-dir-is-a-file", lambda r: ["reward", "sweep", r / "spec.json", "--run-dir", r / "sweep"],
         lambda r: [r / "sweep", "is a file", "expected a directory"],
         setup=lambda r: (write(r / "spec.json", '{"preset": "demo", "cells": {"a": ["seed=1"]}}'),
                          write(r / "sweep", "kept\n"))),
]


# ----------------------------------------------------------------------------------------------------
# Resume from the saved config, another command's run, "did you mean" (issue #33, points 2 and 4)
# ----------------------------------------------------------------------------------------------------

CASES += [
    # the resume starts from the saved seed=3, so only a conflicting key on the resume line is refused
    Case("ppo-resume-conflicts-with-the-saved-seed",
         lambda r: [*_PPO, "--run-dir", r / "run", "--resume", "--no-progress", "seed=1"],
         ["seed: saved 3, requested 1", "another config"], setup=lambda r: toy_run(r, config_of("ppo", "cpu", "seed=3"))),
    Case("dart-resume-of-a-ppo-run", lambda r: [*TRAIN_VERBS["dart"], "--run-dir", r / "run", "--resume", "--no-progress"],
         ["holds a run of `jaxprior ppo train`", "another --run-dir"], setup=_ppo_started),
    Case("ppo-key-without-its-prefix", lambda r: [*_PPO, "--run-dir", r / "run", "num_envs=32"],
         ["'num_envs'", "did you mean 'ppo.num_envs'?"]),
    Case("ppo-nested-key-typo", lambda r: [*_PPO, "--run-dir", r / "run", "ppo.num_env=32"],
         ["'ppo.num_env'", "did you mean 'ppo.num_envs'?", "... and 19 more: --help-config lists every key"]),
]


def test_another_commands_run_and_a_nested_typo_are_short_lines(tmp_path, capsys, monkeypatch):
    """The lines that listed 126 differing keys (1,480 characters) and every key of PPOConfig (519) are short."""
    cases = {c.id: c for c in CASES}
    for name, limit in (("dart-resume-of-a-ppo-run", 130), ("ppo-nested-key-typo", 320)):
        line = run_case(cases[name], tmp_path / name, capsys, monkeypatch)
        shown = line.replace(str(tmp_path / name / "run"), "DIR")  # the line's length without the tmp path
        assert len(shown) <= limit, (len(shown), shown)


def test_resume_starts_from_the_saved_config(tmp_path, capsys):
    """``--resume`` needs no override of the first run's (seed=3): its config is the saved one, with the resume line's
    words on top (``--help-config`` shows the config the resume would run, without building anything)."""
    run = toy_run(tmp_path, config_of("ppo", "cpu", "seed=3", "ppo.total_env_steps=20480"))
    assert main(["ppo", "train", "--run-dir", str(run), "--resume", "--help-config", "ppo.total_env_steps=40960"]) == 0
    rows = {line.split()[0]: line.split()[2] for line in capsys.readouterr().out.splitlines()[3:]
            if line and not line.startswith(" ")}  # a key's row, not a wrapped doc line
    assert rows["seed"] == "3" and rows["ppo.total_env_steps"] == "40960" and rows["ppo.num_envs"] == "64"


def _damage_every_data_file(written: pathlib.Path, step: str, to: pathlib.Path, how: str) -> None:
    """Move the checkpoint directory ``written`` to ``to`` with every array data file of step ``step`` either
    ``flipped`` (8 bytes in its middle inverted) or ``truncated`` to half its length."""
    for f in (written / step / "state").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            data = bytearray(f.read_bytes())
            if how == "flipped":
                middle = len(data) // 2
                data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])
            else:
                del data[len(data) // 2:]
            f.write_bytes(bytes(data))
    shutil.copytree(written, to)
    shutil.rmtree(written)


def test_damaged_checkpoints_through_the_console_script(tmp_path):
    """Issue #33 point 3, as a user sees it: ``.venv/bin/jaxprior`` in a subprocess, on checkpoints with flipped
    bytes and truncated array files (``ppo train --resume`` and ``stride surgery``). Stderr is exactly the one line
    (no ``RuntimeError: Event loop is closed`` tracebacks from tensorstore's threads), exit 2, nothing changed, and
    a resume whose only checkpoint is the damaged one is not told to pick it with ``--resume-step``. The four
    processes run at once (about 40 s of wall time on the loaded 2-core machine)."""
    import os
    import subprocess
    import sys

    script = pathlib.Path(sys.executable).with_name("jaxprior")
    runs = {}
    for how in ("flipped", "truncated"):
        root = tmp_path / f"ppo-{how}"
        state = {f"layer{i}": np.arange(20_000, dtype=np.float32) + i for i in range(8)}
        save_checkpoint(root / "written", state, {"config": config_of("ppo"), "env_steps": 5}, 5)
        _damage_every_data_file(root / "written", "5", root / "run" / "checkpoints", how)
        runs[f"ppo-{how}"] = (root, ["ppo", "train", "--run-dir", root / "run", "--resume", "--no-progress"],
                              "jaxprior ppo train: ", [root / "run" / "checkpoints" / "5", "corrupted",
                                                      "the only checkpoint"])
        root = tmp_path / f"surgery-{how}"
        _damage_every_data_file(policy_checkpoint(root, "written"), "0", root / "policy", how)
        runs[f"surgery-{how}"] = (root, ["stride", "surgery", root / "policy", "--out", root / "new", "--rename", "0",
                                         "walk"], "jaxprior stride surgery: ", [root / "policy" / "0", "corrupted"])
    env = {**os.environ, "JAXPRIOR_COMPILE_CACHE": "off"}
    before = {name: snapshot(root) for name, (root, *_) in runs.items()}
    procs = {name: subprocess.Popen([str(script), *map(str, argv)], cwd=root, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
             for name, (root, argv, _, _) in runs.items()}
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=600)
        root, _, prog, words = runs[name]
        assert proc.returncode == 2, (name, err[-2000:])
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith(prog), (name, len(lines), err[:3000])
        for w in words:
            assert str(w) in lines[0], (name, w, lines[0])
        assert "--resume-step" not in lines[0], (name, lines[0])
        assert snapshot(root) == before[name], name

def test_every_verb_has_cases(tmp_path):
    """The table covers every verb that ``jaxprior --help`` lists (``presets`` takes no input)."""
    from jaxprior.cli import chapter_cli

    covered = {tuple(_prog([str(a) for a in c.argv(tmp_path)]).split()[1:]) for c in CASES}
    for command in experiments.CHAPTERS:
        for verb in chapter_cli(command).VERBS:
            if verb != "presets":
                assert (command, verb) in covered, (command, verb)
    assert ("metrics",) in covered and ("demo",) in covered
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case, tmp_path, capsys, monkeypatch):
    run_case(case, tmp_path / "case", capsys, monkeypatch)
