"""DART end to end: training with checkpoints and exact resume, evaluation, report, attention map (thesis ch. 3).

``train(cfg, run_dir)`` runs the IRIS/DART epoch loop of :class:`jaxprior.dart.agent.DartAgent` (collect, then
tokenizer / world model / actor-critic updates from their start epochs on) through the run driver
(:func:`jaxprior.core.driver.drive`, one epoch per chunk: NaN/Inf guard, checkpoint cadence, progress bar,
Ctrl-C) and writes into ``run_dir``:

* ``metrics.jsonl`` / ``metrics.csv`` / ``tb/``: one row per epoch (:class:`jaxprior.core.reporting.MetricsLogger`):
  mean losses of each component over the epoch's updates (``tokenizer/total``, ``world_model/loss``,
  ``actor_critic/loss`` and their parts), the loss of the epoch's first update (``.../first_...``), collection
  statistics, and wall times under ``time/`` (the only keys that differ between two identical runs);
* ``checkpoints/<epoch>/``: the WHOLE state via :class:`jaxprior.core.checkpoint.Checkpointer` — the three train
  states, the replay, the emulator state of the JAX side, the PRNG key, the counters, and the host emulators'
  :meth:`~jaxprior.envs.atari.AtariBatch.snapshot` as one uint8 leaf (a pickled dict, so it gets the
  checkpoint's CRC like every array; its length is in the metadata to build the restore target). A resumed run
  therefore continues bit-identically (same emulator frames, same keys, same compiled functions);
* ``eval.csv`` (columns ``game,seed,score,protocol``; the score is the mean test-mode return, ``protocol`` says
  whether the test episodes ran under the Atari 100k protocol (:func:`evaluation_protocol`); the format of
  :func:`jaxprior.eval.metrics.load_scores_csv`), ``eval_episodes.csv`` (every episode), ``config.json``,
  ``losses.png`` and ``report.md``.

``attention(checkpoint_dir, out_png)`` draws Fig. 3.3: the policy's attention averaged over layers, heads and ~20
consecutive replayed states, over [CLS, z^1..z^K, MEM], with the MEM token's share (the weight CLS gives MEM).

The command line over these functions is :mod:`jaxprior.dart.cli`.
"""

from __future__ import annotations

import csv
import math
import pathlib
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxprior.core import config as cfglib
from jaxprior.core.checkpoint import Checkpointer
from jaxprior.core.driver import drive, open_run
from jaxprior.core.reporting import MetricsLogger, plot_metrics, progress, read_metrics
from jaxprior.dart import replay as rb
from jaxprior.dart.agent import DartAgent, DartConfig

__all__ = ["train", "attention", "load_checkpoint", "checkpoints_of", "default_attention_png"]

_LOSS_KEYS = ("tokenizer/total", "world_model/loss", "actor_critic/loss", "collect/return")


def checkpoints_of(path: str | pathlib.Path) -> pathlib.Path:
    """The checkpoint directory of ``path``: a run directory's ``checkpoints/``, else ``path`` itself."""
    path = pathlib.Path(path)
    return path / "checkpoints" if (path / "checkpoints").is_dir() else path


def _target(agent: DartAgent, host_len: int) -> dict:
    return {"train": agent.abstract_state(), "host": jax.ShapeDtypeStruct((host_len,), jnp.uint8)}


def _restore(ckpt: Checkpointer, agent: DartAgent, meta: dict):
    """The newest checkpoint's train state; the agent's host emulators are restored in place."""
    restored, meta = ckpt.restore(_target(agent, int(meta["host_len"])))
    agent.restore_host(np.asarray(restored["host"]))
    return agent.place(restored["train"]), meta


def load_checkpoint(checkpoint_dir: str | pathlib.Path, agent: DartAgent | None = None, *,
                    config: DartConfig | None = None):
    """Restore the newest checkpoint under ``checkpoint_dir`` (a run dir or its ``checkpoints/``).

    Returns ``(agent, state, metadata)``; the agent's host emulators are restored in place. Without ``agent`` one
    is built from the checkpoint's config (or ``config``, which must match it)."""
    with Checkpointer(checkpoints_of(checkpoint_dir), create=False) as ckpt:
        meta = ckpt.restore_metadata()
        if agent is None:
            saved = cfglib.from_dict(DartConfig, meta["config"]) if config is None else config
            agent = DartAgent(saved)
        cfglib.compatible(meta["config"], agent.config, where=f"the config of {meta['checkpoint_path']}")
        state, meta = _restore(ckpt, agent, meta)
    return agent, state, meta


def _save(ckpt: Checkpointer, agent: DartAgent, state, epoch: int) -> None:
    host = agent.host_snapshot()
    ckpt.save(epoch, {"train": state, "host": host},
              metadata={"config": cfglib.to_dict(agent.config), "host_len": int(host.size), "epoch": epoch})


def train(cfg: DartConfig, run_dir: str | pathlib.Path, *, resume: bool = False, agent: DartAgent | None = None,
          show_progress: bool = True, resume_step: int | None = None) -> dict[str, Any]:
    """Run (or with ``resume`` continue) a DART training run; returns a summary dict (see the module docstring).

    ``agent`` may be a :class:`DartAgent` built from a config that ``cfg`` may continue
    (:func:`jaxprior.core.config.compatible`: it differs at most in the inert keys and the ``epochs`` budget); its
    compiled functions are reused (e.g. in tests). Raises :class:`~jaxprior.core.driver.RunDirError` for a run dir
    that holds a started run without ``resume``, ``resume`` with no checkpoint, or a resume under another config
    (the same rule), and
    :class:`~jaxprior.core.driver.NonFiniteError` when a metric of an epoch is NaN/Inf (that epoch is not saved).
    ``resume_step`` resumes from that epoch's checkpoint instead of the newest (:func:`~jaxprior.core.driver.open_run`);
    ``epochs`` may grow on resume (the run continues to the new count) but not fall below the epochs done.
    """
    if agent is None:
        agent = DartAgent(cfg)
    cfg = cfg.resolved(agent.num_actions)
    try:
        cfglib.compatible(cfglib.to_dict(agent.config), cfg, where="the agent's config")
    except cfglib.ConfigMismatchError as e:
        raise ValueError(f"dart.train: the agent was built from another config than cfg: {e}") from None
    run_dir = pathlib.Path(run_dir)
    t_start = time.perf_counter()
    ckpt, meta = open_run(run_dir, resume=resume, config_dict=agent.config, max_to_keep=cfg.max_to_keep,
                          resume_step=resume_step)
    eval_key = jax.random.PRNGKey(cfg.seed + 1_000_003)
    order: list[str] = []  # the last epoch's metric names in the order it produced them

    def advance(state, n):
        """One epoch (``n`` is always 1): collection while ``epoch <= collect_epochs``, the component updates and
        the periodic evaluation; every metric as a length-1 array."""
        epoch = int(state.epoch) + 1
        row: dict[str, float] = {}
        t0 = time.perf_counter()
        if epoch <= cfg.collect_epochs:
            state, m = agent.collect_epoch(state)
            row.update(m)
        t1 = time.perf_counter()
        state, m = agent.train_epoch(state)
        row.update(m)
        row["env_steps"] = float(state.env_steps)
        t2 = time.perf_counter()
        row["time/collect_s"], row["time/train_s"] = t1 - t0, t2 - t1
        if cfg.eval_every and epoch % cfg.eval_every == 0 and epoch != cfg.epochs:
            scores = agent.evaluate(state, jax.random.fold_in(eval_key, epoch))
            row["eval/return"] = float(scores.mean())
            if cfg.game == "Crafter":
                row["eval/crafter_score"] = agent.crafter_metrics()["crafter_score"]
        order[:] = list(row)
        return state, {k: np.asarray([v], np.float64) for k, v in row.items()}

    def rows(start, metrics, n):
        """The epoch's one logged row, its columns in the order ``advance`` made them (the driver's
        ``jax.device_get`` returns the metrics dict with sorted keys)."""
        if cfg.jax_native:
            return [(start + 1 + i, row) for i, row in enumerate(pending)]
        return [(start + 1, {k: float(np.asarray(metrics[k])[0]) for k in order})]

    pending: list[dict] = []  # JAX games: the rows of the chunk advance_compiled just ran

    def advance_compiled(state, n):
        """JAX games: ``n`` epochs in one compiled program (:meth:`DartAgent.run_epochs`); the evaluation of
        ``eval_every`` runs after the chunk that holds such an epoch (its row gets ``eval/return``)."""
        first = int(state.epoch) + 1
        t0 = time.perf_counter()
        state, epoch_rows = agent.run_epochs(state, n)
        dt = (time.perf_counter() - t0) / n
        for row in epoch_rows:
            row["time/epoch_s"] = dt
        last = first + n - 1
        if cfg.eval_every and last != cfg.epochs and any(e % cfg.eval_every == 0 for e in range(first, last + 1)):
            scores = agent.evaluate(state, jax.random.fold_in(eval_key, last))
            epoch_rows[-1]["eval/return"] = float(scores.mean())
        pending[:] = epoch_rows
        keys = sorted({k for r in epoch_rows for k in r})  # for the driver's NaN/Inf guard (absent keys: 0)
        return state, {k: np.asarray([r.get(k, 0.0) for r in epoch_rows], np.float64) for k in keys}

    try:
        if meta is not None:
            state, _ = _restore(ckpt, agent, meta)
        else:
            state = agent.init(jax.random.PRNGKey(cfg.seed))
        start = int(state.epoch)
        cfglib.save_json(cfg, run_dir / "config.json")
        logger = MetricsLogger(run_dir, tensorboard=cfg.tensorboard, resume_step=start if meta is not None else None)
        bar = progress(cfg.epochs, desc=f"DART {cfg.game}", unit="epoch", initial=start,
                       disable=None if show_progress else True)
        try:
            # JAX games: one compiled program per checkpoint interval of epochs; host games: one epoch per chunk
            compiled = cfg.jax_native
            result = drive(state, advance=advance_compiled if compiled else advance, done=start, total=cfg.epochs,
                           chunk=cfg.checkpoint_every if compiled else 1, checkpointer=ckpt,
                           save=lambda c, epoch, s: _save(c, agent, s, epoch), logger=logger, rows=rows,
                           checkpoint_every=1 if compiled else cfg.checkpoint_every, bar=bar, postfix=_LOSS_KEYS,
                           what="DART epoch")
        finally:
            bar.close()
            logger.close()
    finally:
        ckpt.close()
    state = result.state
    t_train = time.perf_counter()
    scores = agent.evaluate(state, jax.random.fold_in(eval_key, cfg.epochs))
    t_eval = time.perf_counter()
    _write_eval(run_dir, cfg, scores)
    timings = {"train_s": t_train - t_start, "eval_s": t_eval - t_train, "total_s": t_eval - t_start}
    summary = {"game": cfg.game, "seed": cfg.seed, "epochs": cfg.epochs, "resumed_from": start,
               "env_steps": int(state.env_steps), "eval_mean": float(scores.mean()),
               "eval_returns": scores.tolist(), "timings": timings}
    if cfg.game == "Crafter":  # the thesis' Crafter metric (Hafner 2021, Eq. 1) next to the mean return
        summary.update(agent.crafter_metrics())
    _write_report(run_dir, cfg, summary)
    summary["state"] = state
    return summary


def evaluation_protocol(cfg: DartConfig) -> str:
    """``atari100k`` when the test episodes ran under the Atari 100k protocol (up to 108,000 frames), else what
    was cut (``capped_<N>_frames``); Crafter runs say ``crafter_<N>_steps``. Written to ``eval.csv``."""
    if cfg.game == "Crafter":
        return f"crafter_{cfg.crafter_length}_steps"
    if cfg.jax_native:
        return f"{cfg.game}_{cfg.episode_length(test=True)}_steps"
    return "atari100k" if cfg.eval_max_frames >= ATARI_100K_EVAL_FRAMES else f"capped_{cfg.eval_max_frames}_frames"


#: The frame cap of an Atari 100k test episode (30 minutes of play at 60 frames/s).
ATARI_100K_EVAL_FRAMES = 108_000


def _write_eval(run_dir: pathlib.Path, cfg: DartConfig, scores: np.ndarray) -> None:
    with open(run_dir / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["game", "seed", "score", "protocol"])
        w.writerow([cfg.game, cfg.seed, repr(float(scores.mean())), evaluation_protocol(cfg)])
    with open(run_dir / "eval_episodes.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["game", "seed", "episode", "return"])
        for i, s in enumerate(scores):
            w.writerow([cfg.game, cfg.seed, i, repr(float(s))])


def _write_report(run_dir: pathlib.Path, cfg: DartConfig, summary: dict) -> None:
    rows = read_metrics(run_dir / "metrics.jsonl")
    keys = [k for k in _LOSS_KEYS if any(k in r and math.isfinite(r[k]) for r in rows)]
    lines = [f"# DART on {cfg.game} (seed {cfg.seed})", ""]
    if keys:
        # per epoch, not per env step: after the collection epochs the env steps stop growing
        collected = f"{int(summary['env_steps']):,} env steps collected" if "env_steps" in summary else "env steps"
        plot_metrics(rows, keys, run_dir / "losses.png", title=f"DART {cfg.game}: each loss's mean over an epoch",
                     x="step", xlabel=f"DART epoch ({collected} in all)")
        lines += ["![losses](losses.png)", ""]
    lines += ["| metric | first epoch | last epoch |", "|---|---|---|"]
    for k in keys:
        vals = [r[k] for r in rows if k in r and math.isfinite(r[k])]
        lines.append(f"| {k} | {vals[0]:.4g} | {vals[-1]:.4g} |")
    t = summary["timings"]
    cap = f"step cap {cfg.crafter_length}" if cfg.game == "Crafter" else f"frame cap {cfg.eval_max_frames}"
    lines += ["", f"Evaluation (test mode, temperature {cfg.policy.temperature_test}, {cfg.eval_episodes} episodes, "
                  f"{cap}): mean return {summary['eval_mean']:.2f}; per episode "
                  f"{', '.join(f'{s:g}' for s in summary['eval_returns'])}.",
              f"Env steps: {summary['env_steps']}; epochs {cfg.epochs}; wall time train {t['train_s']:.0f} s, "
              f"eval {t['eval_s']:.0f} s on {jax.devices()[0].platform}.", ""]
    protocol = evaluation_protocol(cfg)
    if protocol.startswith("capped"):
        lines += [f"**Not an Atari 100k score:** test episodes were cut at {cfg.eval_max_frames} frames (the protocol "
                  f"plays up to {ATARI_100K_EVAL_FRAMES:,}), so returns are of shortened games; `eval.csv` says "
                  f"`{protocol}` and `jaxprior metrics atari` refuses it without `--allow-capped`.", ""]
    if cfg.world_model.decode != "sequential":
        lines += [f"World-model decode: `{cfg.world_model.decode}` (parallel observation prediction, Cohen et al. "
                  f"2024), a deviation from the thesis' token-by-token imagination (`jaxprior/dart/world_model.py`, "
                  f"\"Decode options\").", ""]
    if "crafter_score" in summary:
        unlocked = [f"{a} {r:g} %" for a, r in summary["success_rates"].items() if r > 0]
        lines += [f"Crafter score (Hafner 2021, Eq. 1) of the test episodes: {summary['crafter_score']:.2f} %; "
                  f"success rates: {', '.join(unlocked) or 'nothing unlocked'}.", ""]
    (run_dir / "report.md").write_text("\n".join(lines))


# --------------------------------------------------------------------------------------------------
# Attention map (Fig. 3.3)
# --------------------------------------------------------------------------------------------------


def default_attention_png(checkpoint_dir: str | pathlib.Path) -> pathlib.Path:
    """Where :func:`attention` writes by default: ``attention.png`` in the run directory of ``checkpoint_dir``
    (a run dir or its ``checkpoints/``)."""
    return checkpoints_of(checkpoint_dir).parent / "attention.png"


def attention(checkpoint_dir: str | pathlib.Path, out_png: str | pathlib.Path | None = None, *, states: int = 20,
              agent: DartAgent | None = None) -> dict[str, Any]:
    """Layer-, head- and state-averaged attention of the policy over ``states`` consecutive replayed steps.

    The states are the newest ``states`` steps of the first env's replay, run through the policy in order (its
    MEM carried and reset at episode starts, as in collection; :meth:`DartAgent.attention_map`). Writes the heat
    map PNG to ``out_png`` (default :func:`default_attention_png`) and returns ``{"map": (K+2, K+2) list,
    "labels": [...], "states": n, "epoch": ..., "mem_share": float, "png": path}``.
    """
    if states < 1:
        raise ValueError(f"dart.attention: states must be >= 1, got {states}")
    out_png = pathlib.Path(default_attention_png(checkpoint_dir) if out_png is None else out_png)
    agent, state, meta = load_checkpoint(checkpoint_dir, agent)
    steps = rb.stored_steps(state.replay, 0, states)
    n = int(steps["frames"].shape[0])
    if n == 0:
        raise ValueError(f"dart.attention: the replay of {checkpoint_dir} is empty; train for at least one epoch")
    avg, share = agent.attention_map(state.policy.params, state.tokenizer, steps["frames"], steps["ends"])
    avg = np.asarray(avg)
    k = agent.config.policy.tokens_per_obs
    labels = ["CLS"] + [f"z{i + 1}" for i in range(k)] + ["MEM"]
    _plot_attention(avg, labels, float(share), n, out_png, meta.get("epoch"))
    return {"map": avg.tolist(), "labels": labels, "states": n, "epoch": meta.get("epoch"),
            "mem_share": float(share), "png": str(out_png)}


def _plot_attention(avg: np.ndarray, labels: list[str], share: float, n: int, out_png, epoch) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 5.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    im = ax.imshow(avg, cmap="viridis", vmin=0.0)
    ax.set_xticks(range(len(labels)), labels, rotation=90, fontsize=7)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_xlabel("key (attended to)")
    ax.set_ylabel("query")
    ax.set_title(f"DART policy attention, mean of layers/heads/{n} states (epoch {epoch})\n"
                 f"MEM share (CLS -> MEM) = {share:.3f}", fontsize=9)
    fig.colorbar(im, ax=ax, shrink=0.8)
    out = pathlib.Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, format="png")
