"""The run driver: the one host loop of every chunked, compiled training run in jaxprior.

The hot path stays compiled; the driver only works *between* compiled chunks. :func:`open_run` checks the run
directory (one error type, :class:`RunDirError`, for a started run without ``--resume``, a ``--resume`` with
nothing to resume and a resume under another config) and :func:`drive` advances a train state chunk by chunk:

1. ``advance(state, n)`` runs ``n`` iterations (one ``lax.scan`` of PPO updates, one DART epoch, ...) and returns
   their metrics stacked along axis 0;
2. every metric of every iteration is checked for NaN/Inf: the run stops with a :class:`NonFiniteError` naming
   the iteration and the metric, without saving the bad state, so the last good checkpoint is kept;
3. the metrics are logged (JSONL/CSV/TensorBoard through :class:`~jaxprior.core.reporting.MetricsLogger`) and the
   progress bar moves (its ETA counts from the end of the first chunk, so it leaves compilation out);
4. the whole state is checkpointed every ``checkpoint_every`` chunks and at the end;
5. ``stop`` may end the run early (the STRIDE curriculum's success criterion).

A Ctrl-C between or during chunks raises :class:`Interrupted`, whose one-line message names the last checkpoint.

Resume restores the newest checkpoint and continues at the same chunk boundaries, so an interrupted and resumed
CPU run produces bit-identical metrics to an uninterrupted one (``tests/test_driver.py``). :func:`run_ppo` is the
driver applied to :class:`~jaxprior.core.ppo.PPO`; the reward experiment and the STRIDE curriculum call it, and
the DART trainer calls :func:`drive` with its epochs.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from typing import Any, Callable, Mapping, Optional, Sequence

import jax
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import CheckpointError, Checkpointer
from jaxprior.core.reporting import MetricsLogger, format_metrics, progress


class RunDirError(CheckpointError, FileExistsError):
    """A run directory that cannot be used as asked: it holds a started run and ``--resume`` was not given,
    ``--resume`` found nothing to resume, or the run it holds has another config than the one resuming it."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run; ``str()`` is one line naming the last checkpoint and how to continue."""


class NonFiniteError(FloatingPointError):
    """A loss, metric or parameter became NaN/Inf during training."""


def first_nonfinite(metrics: Mapping[str, Any]) -> Optional[tuple[int, dict[str, float]]]:
    """Index of the first iteration with a non-finite metric, and every non-finite metric there.

    ``metrics`` holds per-iteration values stacked along axis 0 (as returned by ``PPO.chunk``).
    """
    arrays = {k: np.asarray(v, dtype=np.float64).reshape(len(np.asarray(v)), -1) for k, v in metrics.items()}
    if not arrays:
        return None
    bad = {k: np.nonzero(~np.isfinite(a).all(axis=1))[0] for k, a in arrays.items()}
    firsts = [int(b[0]) for b in bad.values() if b.size]
    if not firsts:
        return None
    i = min(firsts)
    return i, {k: float(arrays[k][i][~np.isfinite(arrays[k][i])][0]) for k, b in bad.items() if b.size and b[0] == i}


def open_run(run_dir: str | pathlib.Path, *, resume: bool, config_dict: Any, max_to_keep: int = 3,
             checkpoints: str = "checkpoints", resume_step: Optional[int] = None) -> tuple[Checkpointer, Optional[dict]]:
    """The checkpointer of ``run_dir/checkpoints`` and, when resuming, the metadata of the checkpoint to resume.

    Raises :class:`RunDirError` when ``run_dir`` is a file, when it holds checkpoints (or an earlier run's
    ``metrics.jsonl``, which a new run would mix with its own rows) and ``resume`` is false,
    when ``resume`` is true and it holds none, and when the saved config is not one ``config_dict`` may continue
    (:func:`jaxprior.core.config.compatible`: the message lists the differing keys). ``config_dict`` is the run's
    config: a config instance, or a mapping whose values may be config instances (their inert fields and budget
    keys are the ones a resume may change). Returns ``(checkpointer, None)`` for a fresh run.

    ``resume_step`` (``--resume-step N``, implies ``resume``) resumes from checkpoint ``N`` instead of the newest
    (e.g. when the newest is damaged); a step that is not on disk raises :class:`RunDirError` listing those that
    are. Once every check has passed, the checkpoints after ``N`` are deleted (the resumed run writes them again;
    the metrics after ``N`` are dropped by :class:`~jaxprior.core.reporting.MetricsLogger` ``resume_step``).

    A budget key of the config (its class's ``RESUME_BUDGET``, e.g. ``{"ppo.total_env_steps": "env_steps"}``: the
    key and the checkpoint-metadata counter of how much of it is done) may differ on resume, so a finished run can
    be extended, but not fall below what was done: that raises :class:`RunDirError` naming both numbers.

    Every check (:func:`check_run`) comes before anything is written: a refused call leaves ``run_dir`` as it was.
    """
    metadata = check_run(run_dir, resume=resume, config_dict=config_dict, checkpoints=checkpoints,
                         resume_step=resume_step)
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = Checkpointer(run_dir / checkpoints, max_to_keep=max_to_keep)
    if metadata is not None and resume_step is not None:
        for step in ckpt.all_steps():
            if step > resume_step:
                ckpt.delete(step)
    return ckpt, metadata


def check_run(run_dir: str | pathlib.Path, *, resume: bool, config_dict: Any, checkpoints: str = "checkpoints",
              resume_step: Optional[int] = None, verify: bool = False) -> Optional[dict]:
    """Every refusal of :func:`open_run` (same arguments), writing nothing: a verb can call it before it builds
    and compiles its trainer, so that a bad run directory is refused at once. Returns the metadata of the
    checkpoint a resume continues from, or ``None`` for a fresh run. With ``verify`` that checkpoint's arrays
    are also read and checked (:meth:`~jaxprior.core.checkpoint.Checkpointer.verify`), so a damaged one is
    refused (:class:`~jaxprior.core.checkpoint.CorruptCheckpointError`) before the program restoring it exists.
    """
    run_dir = pathlib.Path(run_dir)
    if resume_step is not None:
        resume = True
    if run_dir.exists() and not run_dir.is_dir():
        raise RunDirError(f"run directory {run_dir} is a file; expected a directory (or a path that does not exist)")
    with Checkpointer(run_dir / checkpoints, create=False) as ckpt:
        latest = ckpt.latest_step()
        if not resume:
            if latest is not None:
                raise RunDirError(f"{ckpt.directory} already holds a started run (latest checkpoint {latest}); pass "
                                  "--resume to continue it, or choose another --run-dir")
            if (run_dir / "metrics.jsonl").exists():  # an earlier run's log (killed before its first checkpoint)
                raise RunDirError(f"{run_dir} holds an earlier run's metrics.jsonl but no checkpoint to resume; "
                                  "choose another --run-dir (or delete that directory) to start a new run")
            return None
        if latest is None:
            raise RunDirError(f"nothing to resume: {ckpt.directory} holds no checkpoint; start the run without --resume")
        steps = ckpt.all_steps()
        if resume_step is not None and resume_step not in steps:
            raise RunDirError(f"--resume-step {resume_step}: {ckpt.directory} holds no checkpoint {resume_step}; "
                              f"expected one of the available steps {steps}")
        metadata = ckpt.restore_metadata(resume_step)
        saved = metadata.get("config")
        if not isinstance(saved, Mapping):
            raise RunDirError(f"{ckpt.directory}: checkpoint {metadata['step']} holds no config in its metadata; "
                              "expected a checkpoint written by a jaxprior run, or choose another --run-dir")
        try:
            cfglib.compatible(saved, config_dict, where=f"checkpoint {metadata['step']}'s config")
        except cfglib.ConfigMismatchError as err:
            raise RunDirError(f"cannot resume {ckpt.directory} under another config: {err}; resume with the run's "
                              "own config (a key=value may change only its budget and inert keys), or choose "
                              "another --run-dir") from None
        _check_budget(metadata, config_dict, ckpt.directory)
        if verify:
            ckpt.verify(metadata["step"])
    return metadata


def saved_config(run_dir: str | pathlib.Path, *, resume_step: Optional[int] = None,
                 checkpoints: str = "checkpoints") -> Optional[dict]:
    """The config saved with the checkpoint a resume of ``run_dir`` continues from (``resume_step``, else the newest),
    or ``None`` where there is none to read (no such directory, checkpoint or step: :func:`check_run` then says
    what is missing). A resume starts from it, with the resume line's overrides on top
    (:func:`jaxprior.core.commands.load_config`). A damaged metadata file raises
    :class:`~jaxprior.core.checkpoint.CorruptCheckpointError`."""
    directory = pathlib.Path(run_dir) / checkpoints
    if not directory.is_dir():
        return None
    with Checkpointer(directory, create=False) as ckpt:
        steps = ckpt.all_steps()
        if not steps or (resume_step is not None and resume_step not in steps):
            return None
        config = ckpt.restore_metadata(resume_step).get("config")
    return config if isinstance(config, Mapping) else None


def checkpoint_roots(run_dir: str | pathlib.Path) -> list[pathlib.Path]:
    """Every directory under ``run_dir`` (itself included) that a :class:`Checkpointer` wrote: one holding a
    numbered step directory with an ``index`` item. A chapter's run keeps several (a STRIDE behaviour keeps its
    PPO, policy and discriminator checkpoints, the reward experiment one per setting and seed)."""
    run_dir = pathlib.Path(run_dir)
    if not run_dir.is_dir():
        return []
    candidates = [run_dir, *sorted(p for p in run_dir.rglob("*") if p.is_dir())]
    return [d for d in candidates
            if any(c.name.isdigit() and (c / "index").exists() for c in d.iterdir() if c.is_dir())]


def verify_run_checkpoints(run_dir: str | pathlib.Path, *, resume_step: Optional[int] = None) -> int:
    """Read and check (shape, dtype, CRC-32: :meth:`~jaxprior.core.checkpoint.Checkpointer.verify`) the
    checkpoint a resume of ``run_dir`` would restore from each of its :func:`checkpoint_roots`: step
    ``resume_step`` where that root holds it, its latest step otherwise. A chapter's ``--resume`` calls this
    before it builds and compiles anything, so a damaged array costs no compilation; raises
    :class:`~jaxprior.core.checkpoint.CorruptCheckpointError` naming the file. Returns how many were checked."""
    checked = 0
    for root in checkpoint_roots(run_dir):
        with Checkpointer(root, create=False) as ckpt:
            steps = ckpt.all_steps()
            if steps:
                ckpt.verify(resume_step if resume_step in steps else steps[-1])
                checked += 1
    return checked


def _check_budget(metadata: Mapping[str, Any], config_dict: Any, where: pathlib.Path) -> None:
    """Refuse (:class:`RunDirError`) a budget key of ``config_dict`` below what the checkpoint has done."""
    requested = cfglib.flatten(cfglib.as_dict(config_dict))
    for key, done_key in cfglib.resume_rules(config_dict)[1].items():
        if key not in requested or done_key not in metadata:
            continue
        value, done = requested[key], metadata[done_key]
        if value < done:
            raise RunDirError(f"cannot resume {where} with {key} = {value}: the run has already done {done} "
                              f"({done_key} of checkpoint {metadata.get('step')}); a budget may grow on resume "
                              f"but not shrink below what was done (expected {key} >= {done})")


def runs_holding_step(run_dirs: Sequence[str | pathlib.Path], step: int,
                      checkpoints: str = "checkpoints") -> list[pathlib.Path]:
    """The run directories among ``run_dirs`` whose checkpoints hold ``step`` (``--resume-step`` of a verb that
    runs several sub-runs: it applies to each sub-run that has that checkpoint). Raises :class:`RunDirError`
    listing every run's available steps when none holds it."""
    found, listed = [], []
    for d in map(pathlib.Path, run_dirs):
        with Checkpointer(d / checkpoints, create=False) as ckpt:
            steps = ckpt.all_steps()
        if steps:
            listed.append(f"{d}: {steps}")
        if step in steps:
            found.append(d)
    if not found:
        where = "; ".join(listed) if listed else "no run holds any checkpoint"
        raise RunDirError(f"--resume-step {step}: no run to resume holds checkpoint {step}; expected one of the "
                          f"available steps ({where})")
    return found


@dataclasses.dataclass
class DriveResult:
    """What :func:`drive` returns: the final state, iterations done, the last logged row and wall seconds."""

    state: Any
    done: int
    last: dict
    wall_s: float
    stopped: bool  # ``stop`` ended the run before ``total``


def restart_clock(bar: Any) -> None:
    """Restart a tqdm bar's clock and rate estimate at its current count (e.g. after a chunk that compiled)."""
    n = bar.n
    bar.reset(total=bar.total)
    bar.initial = bar.n = bar.last_print_n = n
    bar.refresh()


def per_iteration_rows(start: int, metrics: Mapping[str, Any], n: int) -> list[tuple[int, dict]]:
    """Default rows: one per iteration ``start + 1 .. start + n``, each metric as a float."""
    return [(start + i + 1, {k: float(np.asarray(v)[i]) for k, v in metrics.items()}) for i in range(n)]


def drive(
    state: Any,
    *,
    advance: Callable[[Any, int], tuple[Any, Mapping[str, Any]]],
    done: int,
    total: int,
    chunk: int,
    checkpointer: Checkpointer,
    save: Callable[[Checkpointer, int, Any], None],
    logger: Optional[MetricsLogger] = None,
    rows: Callable[[int, Mapping[str, Any], int], list[tuple[int, dict]]] = per_iteration_rows,
    checkpoint_every: int = 1,
    bar: Any = None,
    postfix: Sequence[str] = (),
    what: str = "update",
    stop: Optional[Callable[[Any, int, list[dict]], bool]] = None,
    restart_eta: bool = True,
) -> DriveResult:
    """Advance ``state`` from ``done`` to ``total`` iterations in chunks of ``chunk`` (the last may be shorter).

    Args:
      advance: ``(state, n) -> (state, metrics)``: ``n`` iterations, metrics stacked along axis 0 (length ``n``).
      save: ``save(checkpointer, iteration, state)`` writes a checkpoint; called after every ``checkpoint_every``
        chunks (counted from iteration 0, so a resumed run saves where the uninterrupted one does) and at the end.
      rows: turns a chunk's metrics into ``[(step, row), ...]`` for the logger (default: one row per iteration).
      bar: a progress bar (:func:`~jaxprior.core.reporting.progress`) moved by each chunk; ``postfix`` names the
        row keys it shows. The driver neither creates nor closes it, so several runs can share one bar. With
        ``restart_eta`` the bar's clock restarts after the first chunk, so its rate and ETA leave compilation out.
      what: the iteration's name in messages ("PPO update", "DART epoch").
      stop: ``stop(state, done, rows_of_this_chunk) -> bool``, asked after each chunk has been logged and
        checkpointed; ``True`` ends the run there (the state is checkpointed whatever ``checkpoint_every``).

    Raises :class:`NonFiniteError` (state not saved) and :class:`Interrupted` (Ctrl-C).
    """
    t0 = time.perf_counter()
    last: dict = {}
    chunk_index = done // chunk
    first = True
    stopped = False
    try:
        while done < total:
            n = min(chunk, total - done)
            new_state, metrics = advance(state, n)
            metrics = jax.device_get(metrics)
            bad = first_nonfinite(metrics)
            if bad is not None:
                i, values = bad
                latest = checkpointer.latest_step()
                where = (f"the last good checkpoint ({what.split()[-1]} {latest}) is kept in {checkpointer.directory}"
                         if latest is not None else "no checkpoint had been written yet")
                listed = ", ".join(f"{k}={v}" for k, v in sorted(values.items()))
                raise NonFiniteError(f"non-finite metrics at {what} {done + i + 1}: {listed}; training stopped and {where}")
            state = new_state
            chunk_rows = rows(done, metrics, n)
            for step, row in chunk_rows:
                if logger is not None:
                    logger.log(step, row)
                last = row
            done += n
            chunk_index += 1
            stopped = stop is not None and stop(state, done, [r for _, r in chunk_rows])
            if stopped or chunk_index % checkpoint_every == 0 or done >= total:
                save(checkpointer, done, state)
            if bar is not None:
                bar.update(n)
                if first and restart_eta:
                    restart_clock(bar)
                if postfix:
                    bar.set_postfix_str(format_metrics(last, list(postfix)))
            first = False
            if stopped:
                break
    except KeyboardInterrupt:
        latest = checkpointer.latest_step()
        where = (f"the last checkpoint is {what} {latest} in {checkpointer.directory}; continue with --resume"
                 if latest is not None else f"no checkpoint was written yet in {checkpointer.directory}")
        raise Interrupted(f"interrupted at {what} {done}: {where}") from None
    return DriveResult(state=state, done=done, last=last, wall_s=time.perf_counter() - t0, stopped=stopped)


def run_ppo(
    ppo,
    *,
    run_dir: str | pathlib.Path,
    seed: int,
    config_dict: Mapping[str, Any],
    resume: bool = False,
    resume_step: Optional[int] = None,
    checkpoint_every: int = 1,
    keep_checkpoints: int = 3,
    show_progress: bool = True,
    evaluate: bool = True,
    stop_after_updates: Optional[int] = None,
    initial_state: Any = None,
    bar: Any = None,
    desc: str = "ppo",
    stop: Optional[Callable[[Any, int, list[dict]], bool]] = None,
    postfix: Sequence[str] = ("episode_return", "policy_loss", "value_loss"),
) -> dict:
    """Train ``ppo`` (a :class:`~jaxprior.core.ppo.PPO`) to ``config.num_updates`` iterations with :func:`drive`.

    Args:
      run_dir: where ``metrics.jsonl/csv``, ``tb/`` and ``checkpoints/`` go.
      config_dict: the full experiment config, a config instance or a mapping of them (stored in every
        checkpoint; resume refuses one it may not continue, :func:`open_run`).
      resume: continue from the newest checkpoint in ``run_dir/checkpoints`` (:class:`RunDirError` if there is
        none, or if the checkpoints exist and ``resume`` is false).
      resume_step: as in :func:`open_run` (resume from checkpoint ``N``).
      stop_after_updates: stop (after checkpointing) once this many iterations are done — a deliberate
        interruption, used to test that resume is exact.
      initial_state: start from this train state instead of ``ppo.init(PRNGKey(seed))`` (ignored on resume,
        which restores the checkpoint); e.g. a fresh state whose hook state was edited. With ``ppo.mesh`` it is
        placed in the mesh's layout first (:func:`jaxprior.core.parallel.shard_train_state`).
      bar: an outer progress bar to move instead of a bar of this run's own (labelled ``desc``).
      stop: handed to :func:`drive` (e.g. a success criterion); the run then ends early, unevaluated.
      postfix: the metrics the progress bar shows.

    Returns a summary dict (updates, env steps, wall-clock, steps/s, last metrics, evaluation, ``state``).
    ``wall_s`` is this call's training time; ``train_wall_s`` adds that of the earlier calls up to the checkpoint
    this call resumed from (each checkpoint's metadata carries it), i.e. the whole run's training time.
    """
    c = ppo.config
    run_dir = pathlib.Path(run_dir)
    ckpt, metadata = open_run(run_dir, resume=resume, config_dict=config_dict, max_to_keep=keep_checkpoints,
                              resume_step=resume_step)
    # the physics engine of the env (envs/cphysics.py): a resume continues only under the engine that wrote it
    physics = getattr(getattr(ppo, "env", None), "physics", None)
    if metadata is not None and physics is not None and metadata.get("physics", "mjx") != physics:
        raise RunDirError(f"cannot resume {run_dir}: its checkpoints ran on physics={metadata.get('physics', 'mjx')}, "
                          f"this run would use physics={physics}; pass physics={metadata.get('physics', 'mjx')}")
    key = jax.random.PRNGKey(seed)
    if ppo.mesh is not None:
        from jaxprior.core import parallel

        init = lambda k: parallel.init_sharded(ppo.init, k, ppo.mesh)  # noqa: E731
    else:
        init = jax.jit(ppo.init)
    try:
        if metadata is not None:
            target = jax.eval_shape(ppo.init, key)
            if ppo.mesh is not None:
                shardings = parallel.train_state_shardings(target, ppo.mesh)
                target = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), target, shardings)
            state, _ = ckpt.restore(target, step=metadata["step"])
        elif initial_state is None:
            state = init(key)
        elif ppo.mesh is not None:  # e.g. an edited fresh state built on one device: onto the mesh's layout
            state = parallel.shard_train_state(initial_state, ppo.mesh)
        else:
            state = initial_state
        done = int(state.update_step)
        total = c.num_updates if stop_after_updates is None else min(c.num_updates, stop_after_updates)
        logger = MetricsLogger(run_dir, resume_step=done if metadata is not None else None, tb_step_key="env_steps")
        own_bar = bar is None
        if own_bar:
            bar = progress(c.num_updates, desc=desc, unit="update", disable=None if show_progress else True)
            bar.update(done)

        def rows(start, metrics, n):
            out = per_iteration_rows(start, metrics, n)
            for step, row in out:
                row["env_steps"] = float(step * c.batch_size)
            return out

        # Training wall-clock over every call of this run, up to each checkpoint: what the earlier calls had
        # when the checkpoint resumed here was written (0 for checkpoints older than this key), plus this call's
        # time since it started training.
        wall_before = float(metadata.get("train_wall_s", 0.0)) if metadata is not None else 0.0
        t_call = time.perf_counter()
        saved_config = cfglib.as_dict(config_dict)

        def save(checkpointer, done, state):
            checkpointer.save(done, state, metadata={"config": saved_config, "update": done, "physics": physics,
                                                      "env_steps": done * c.batch_size,
                                                      "train_wall_s": wall_before + time.perf_counter() - t_call})

        steps_at_start = done
        try:
            result = drive(state, advance=ppo.chunk, done=done, total=total, chunk=c.updates_per_chunk,
                           checkpointer=ckpt, save=save, logger=logger, rows=rows, checkpoint_every=checkpoint_every,
                           bar=bar, postfix=postfix, what="PPO update",
                           stop=stop, restart_eta=own_bar)
        finally:
            if own_bar:
                bar.close()
            logger.close()
        state, done, wall = result.state, result.done, result.wall_s
        last = result.last
        if not last and done > 0:  # nothing left to train (a finished run resumed): its last logged row
            from jaxprior.core.reporting import read_metrics

            logged = read_metrics(run_dir / "metrics.jsonl") if (run_dir / "metrics.jsonl").exists() else []
            last = {k: v for k, v in logged[-1].items() if k != "step"} if logged else {}
        summary = {
            "updates": done,
            "updates_this_call": done - steps_at_start,
            "env_steps": done * c.batch_size,
            "wall_s": wall,
            "train_wall_s": wall_before + wall,
            "env_steps_per_s": (done - steps_at_start) * c.batch_size / wall if done > steps_at_start else math.nan,
            "last": last,
        }
        if stop is not None:
            summary["stopped"] = result.stopped
        if evaluate and done >= c.num_updates:
            ev = jax.device_get(ppo.evaluate(state, jax.random.PRNGKey(seed + 10_000)))
            summary["eval"] = {k: float(v) for k, v in ev.items()}
    finally:
        ckpt.close()
    summary["state"] = state
    return summary
