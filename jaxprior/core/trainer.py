"""Host-side driver for compiled trainers: chunks, metrics, progress bar, checkpoints, resume, NaN guard.

The hot path stays compiled: the driver calls ``ppo.chunk(state, n)`` (``n`` PPO iterations in one
``lax.scan``) and only between chunks does it (1) check every metric of every iteration for NaN/Inf and
stop with a message naming the iteration and the metric, without saving the bad state, so the last good
checkpoint is kept; (2) append the metrics to JSONL/CSV/TensorBoard; (3) save the whole
:class:`~jaxprior.core.ppo.TrainState` with Orbax every ``checkpoint_every`` chunks.

Resume restores the newest checkpoint and continues at the same chunk boundaries, so an interrupted and
resumed CPU run produces bit-identical metrics to an uninterrupted one (``tests/test_trainer.py``).
"""

from __future__ import annotations

import math
import pathlib
import time
from typing import Any, Mapping, Optional

import jax
import numpy as np

from jaxprior.core.checkpoint import Checkpointer, check_config
from jaxprior.core.logging import MetricsLogger, format_metrics, progress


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


def run_ppo(
    ppo,
    *,
    run_dir: str | pathlib.Path,
    seed: int,
    config_dict: Mapping[str, Any],
    resume: bool = False,
    checkpoint_every: int = 1,
    keep_checkpoints: int = 3,
    show_progress: bool = True,
    evaluate: bool = True,
    stop_after_updates: Optional[int] = None,
    initial_state: Any = None,
) -> dict:
    """Train ``ppo`` (a :class:`~jaxprior.core.ppo.PPO`) to ``config.num_updates`` iterations.

    Args:
      run_dir: where ``metrics.jsonl/csv``, ``tb/`` and ``checkpoints/`` go.
      config_dict: the full experiment config (stored in every checkpoint; resume refuses a different one).
      resume: continue from the newest checkpoint in ``run_dir/checkpoints`` (error if there is none).
      stop_after_updates: stop (after checkpointing) once this many iterations are done — a deliberate
        interruption, used to test that resume is exact.
      initial_state: start from this train state instead of ``ppo.init(PRNGKey(seed))`` (ignored on resume,
        which restores the checkpoint); e.g. a fresh state whose hook state was edited.

    Returns a summary dict (updates, env steps, wall-clock, steps/s, last metrics, evaluation).
    """
    c = ppo.config
    run_dir = pathlib.Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt = Checkpointer(run_dir / "checkpoints", max_to_keep=keep_checkpoints)
    key = jax.random.PRNGKey(seed)
    if ppo.mesh is not None:
        from jaxprior.core import parallel

        init = lambda k: parallel.init_sharded(ppo.init, k, ppo.mesh)  # noqa: E731
    else:
        init = jax.jit(ppo.init)
    if resume:
        target = jax.eval_shape(ppo.init, key)
        if ppo.mesh is not None:
            from jaxprior.core import parallel

            shardings = parallel.train_state_shardings(target, ppo.mesh)
            target = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), target, shardings)
        metadata = ckpt.restore_metadata()
        check_config(metadata, dict(config_dict))
        state, metadata = ckpt.restore(target)
    else:
        if ckpt.latest_step() is not None:
            raise FileExistsError(
                f"{ckpt.directory} already holds checkpoints (latest step {ckpt.latest_step()}); "
                "pass --resume to continue that run or choose another --run-dir"
            )
        state = init(key) if initial_state is None else initial_state
    done = int(state.update_step)
    total = c.num_updates if stop_after_updates is None else min(c.num_updates, stop_after_updates)
    logger = MetricsLogger(run_dir, resume_step=done if resume else None)
    bar = progress(c.num_updates, desc="ppo", unit="update", disable=None if show_progress else True)
    bar.update(done)
    t0 = time.perf_counter()
    steps_at_start = done
    last: dict = {}
    chunk_index = done // c.updates_per_chunk
    try:
        while done < total:
            n = min(c.updates_per_chunk, total - done)
            new_state, metrics = ppo.chunk(state, n)
            metrics = jax.device_get(metrics)
            bad = first_nonfinite(metrics)
            if bad is not None:
                i, values = bad
                latest = ckpt.latest_step()
                where = f"the last good checkpoint (update {latest}) is kept in {ckpt.directory}" if latest is not None else "no checkpoint had been written yet"
                listed = ", ".join(f"{k}={v}" for k, v in sorted(values.items()))
                raise NonFiniteError(f"non-finite metrics at PPO update {done + i + 1}: {listed}; training stopped and {where}")
            state = new_state
            for i in range(n):
                row = {k: float(np.asarray(v)[i]) for k, v in metrics.items()}
                row["env_steps"] = float((done + i + 1) * c.batch_size)
                logger.log(done + i + 1, row)
                last = row
            done += n
            chunk_index += 1
            bar.update(n)
            bar.set_postfix_str(format_metrics(last, ["episode_return", "policy_loss", "value_loss"]))
            if chunk_index % checkpoint_every == 0 or done >= total:
                ckpt.save(done, state, metadata={"config": dict(config_dict), "update": done, "env_steps": done * c.batch_size})
    finally:
        bar.close()
        logger.close()
    wall = time.perf_counter() - t0
    summary = {
        "updates": done,
        "env_steps": done * c.batch_size,
        "wall_s": wall,
        "env_steps_per_s": (done - steps_at_start) * c.batch_size / wall if wall > 0 else math.nan,
        "last": last,
    }
    if evaluate and done >= c.num_updates:
        ev = jax.device_get(ppo.evaluate(state, jax.random.PRNGKey(seed + 10_000)))
        summary["eval"] = {k: float(v) for k, v in ev.items()}
    ckpt.close()
    summary["state"] = state
    return summary


# ---------------------------------------------------------------------------------------------------
# A complete PPO experiment on a Brax environment (used by `jaxprior ppo train` and the demo).
# ---------------------------------------------------------------------------------------------------
import dataclasses  # noqa: E402
from typing import Literal  # noqa: E402

from jaxprior.config import field  # noqa: E402
from jaxprior.core.ppo import PPOConfig  # noqa: E402


@dataclasses.dataclass(frozen=True)
class PPORunConfig:
    """PPO on a Brax environment: what ``jaxprior ppo train`` runs."""

    env: str = field("inverted_pendulum", doc="Brax environment name (brax.envs registry).")
    backend: Literal["generalized", "mjx", "spring", "positional"] = field("generalized", doc="Brax physics backend.")
    seed: int = field(0, doc="PRNG seed of the whole run (init, env resets, sampling).")
    num_devices: int = field(1, doc="Devices to shard the worlds over (0 = all visible devices).", low=0)
    checkpoint_every: int = field(1, doc="Save a checkpoint every this many compiled chunks.", low=1)
    keep_checkpoints: int = field(3, doc="Checkpoints kept on disk (oldest deleted first).", low=1)
    ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters.")


def build_ppo(cfg: PPORunConfig, hooks=(), network=None):
    """Create the env, mesh and :class:`~jaxprior.core.ppo.PPO` for a :class:`PPORunConfig`."""
    from jaxprior.core.ppo import make_train
    from jaxprior.envs.brax_envs import BraxEnv

    env = BraxEnv(cfg.env, backend=cfg.backend)
    mesh = None
    if cfg.num_devices != 1:
        from jaxprior.core import parallel

        mesh = parallel.make_mesh(None if cfg.num_devices == 0 else cfg.num_devices)
    return make_train(cfg.ppo, env, hooks=hooks, network=network, mesh=mesh)
