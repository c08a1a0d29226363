"""Data parallelism over devices with ``jax.sharding``: one mesh axis over the world (env/batch) axis.

Every leaf of :class:`jaxprior.core.ppo.TrainState` that has a per-world leading axis (``worlds``,
``hook_carries``) is sharded over the mesh axis ``"batch"``; parameters, optimiser state, normaliser,
hook models and the key are replicated. The compiled chunk is ``jit``-ed with these in/out shardings and
XLA's SPMD partitioner splits the vmapped env step, the policy forward passes and the rollout across
devices; reductions (losses, normaliser statistics, advantage normalisation) stay global, so a sharded
run computes the same numbers as a single-device run up to floating-point reduction order.

Multi-host: :func:`initialize_distributed` calls ``jax.distributed.initialize`` when the coordinator
settings are present in the environment; every process then builds the state with the same key under
``jit(..., out_shardings=...)`` (see :func:`init_sharded`), so no host-local data has to be assembled.

Every trainer takes its mesh from a ``num_devices`` config key through :func:`mesh_for` (0 = all visible
devices, 1 = no mesh: the single-device program, unchanged). What each trainer shards:

* PPO (``core/ppo.py``; the Brax PPO, the chapter-2 reward experiment, every STRIDE behaviour): the world
  axis of ``TrainState.worlds`` and ``hook_carries`` (:func:`train_state_shardings`); the rollout, the
  hook rewards, GAE and the SGD minibatches follow from it under SPMD.
* DART (``dart/agent.py``): nothing of its state; the batches its compiled steps sample from the replicated
  replay (frames, segments, contexts and so the imagination batch) are constrained to the batch axis
  (:func:`constrain_batch`) and parameters / optimiser states stay replicated, so each device computes its
  share of the batch and XLA all-reduces the gradient of the global mean loss inside the step.

:func:`check_batch` turns a batch size that the device count does not divide into one line naming the key.
"""

from __future__ import annotations

import os
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from jaxprior.core.config import ConfigError

BATCH_AXIS = "batch"
_DISTRIBUTED = False  # set once jax.distributed has been started in this process


def initialize_distributed() -> bool:
    """Start ``jax.distributed`` when multi-host settings are present; return whether it was started.

    Reads ``JAXPRIOR_COORDINATOR`` (host:port), ``JAXPRIOR_NUM_PROCESSES`` and ``JAXPRIOR_PROCESS_ID``
    (falling back to JAX's own ``JAX_COORDINATOR_ADDRESS``/``JAX_NUM_PROCESSES``/``JAX_PROCESS_ID``).
    With none set it does nothing (single host). A partial setting is an error naming what is missing.
    Every ``jaxprior`` verb calls it first (:func:`jaxprior.core.commands.run_verb`); a second call in the
    same process returns ``True`` without starting again.
    """
    global _DISTRIBUTED
    if _DISTRIBUTED:
        return True
    names = {
        "coordinator_address": ("JAXPRIOR_COORDINATOR", "JAX_COORDINATOR_ADDRESS"),
        "num_processes": ("JAXPRIOR_NUM_PROCESSES", "JAX_NUM_PROCESSES"),
        "process_id": ("JAXPRIOR_PROCESS_ID", "JAX_PROCESS_ID"),
    }
    values = {}
    for arg, keys in names.items():
        for k in keys:
            if os.environ.get(k):
                values[arg] = os.environ[k]
                break
    if not values:
        return False
    missing = [f"{names[a][0]} (or {names[a][1]})" for a in names if a not in values]
    if missing:
        raise ValueError(f"initialize_distributed: multi-host settings are incomplete; missing {', '.join(missing)}")
    jax.distributed.initialize(
        coordinator_address=values["coordinator_address"],
        num_processes=int(values["num_processes"]),
        process_id=int(values["process_id"]),
    )
    _DISTRIBUTED = True
    return True


def make_mesh(num_devices: Optional[int] = None) -> Mesh:
    """A 1-D mesh named ``"batch"`` over the first ``num_devices`` devices (all by default)."""
    devices = jax.devices()
    n = len(devices) if num_devices is None else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"make_mesh: num_devices must be in [1, {len(devices)}] (devices visible), got {n}")
    return Mesh(np.asarray(devices[:n]), (BATCH_AXIS,))


def mesh_for(num_devices: int, *, key: str = "num_devices") -> Optional[Mesh]:
    """The mesh a trainer's ``num_devices`` config key asks for, or ``None`` for the single-device program.

    ``0`` means every visible device, ``n >= 1`` the first ``n``; a request that resolves to one device gives
    ``None`` (no shardings, no constraints: the program of a run without a mesh). ``key`` names the config
    key in the one-line :class:`~jaxprior.core.config.ConfigError` for a count above the visible devices.
    """
    visible = jax.device_count()
    if num_devices < 0 or num_devices > visible:
        raise ConfigError(f"{key} = {num_devices}: expected 0 (all devices) or 1..{visible} "
                          f"(the devices visible to jax)")
    n = visible if num_devices == 0 else num_devices
    return None if n == 1 else make_mesh(n)


def num_devices(mesh: Optional[Mesh]) -> int:
    """Devices along the batch axis of ``mesh`` (1 without a mesh)."""
    return 1 if mesh is None else int(mesh.shape[BATCH_AXIS])


def check_batch(mesh: Optional[Mesh], key: str, value: int) -> None:
    """One-line :class:`~jaxprior.core.config.ConfigError` when the config key ``key`` = ``value`` (a batch
    size split over the mesh's batch axis) is not a multiple of the device count."""
    n = num_devices(mesh)
    if value % n:
        raise ConfigError(f"{key} = {value} is split over {n} devices; expected a multiple of {n} "
                          f"(e.g. {key}={max(n, value // n * n)}), or set num_devices to a divisor of {value}")


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P(BATCH_AXIS))


def _check_divisible(state, mesh: Mesh):
    n = mesh.shape[BATCH_AXIS]
    for leaf in jax.tree.leaves((state.worlds, state.hook_carries)):
        if leaf.shape and leaf.shape[0] % n:
            raise ConfigError(
                f"ppo.num_envs = {leaf.shape[0]} worlds are split over {n} devices; expected a multiple of {n} "
                f"(e.g. ppo.num_envs={max(n, leaf.shape[0] // n * n)}), or set num_devices to a divisor of "
                f"{leaf.shape[0]}"
            )


def train_state_shardings(state, mesh: Mesh):
    """Shardings for a :class:`~jaxprior.core.ppo.TrainState`: per-world leaves split, the rest replicated."""
    _check_divisible(state, mesh)
    rep, bat = replicated(mesh), batch_sharded(mesh)
    shardings = jax.tree.map(lambda _: rep, state)
    return shardings.replace(
        worlds=jax.tree.map(lambda _: bat, state.worlds),
        hook_carries=jax.tree.map(lambda _: bat, state.hook_carries),
    )


def constrain_train_state(state, mesh: Mesh):
    """``with_sharding_constraint`` of a train state inside a compiled loop (keeps the layout stable)."""
    return jax.lax.with_sharding_constraint(state, train_state_shardings(state, mesh))


def shard_train_state(state, mesh: Mesh):
    """Place an existing (single-host) train state onto the mesh."""
    return jax.device_put(state, train_state_shardings(state, mesh))


def init_sharded(init_fn, key: jax.Array, mesh: Mesh) -> Any:
    """Build a train state directly in its sharded layout (works across hosts: same key everywhere)."""
    abstract = jax.eval_shape(init_fn, key)
    return jax.jit(init_fn, out_shardings=train_state_shardings(abstract, mesh))(key)


def constrain_batch(tree, mesh: Optional[Mesh], axis: int = 0):
    """``with_sharding_constraint`` splitting axis ``axis`` of every array leaf of ``tree`` over the mesh's
    batch axis (inside a compiled step); the identity without a mesh, so the single-device program is the
    unconstrained one. Leaves with fewer dimensions than ``axis + 1`` stay replicated."""
    if mesh is None:
        return tree

    def one(x):
        if jnp.ndim(x) <= axis:
            return jax.lax.with_sharding_constraint(x, replicated(mesh))
        spec = (None,) * axis + (BATCH_AXIS,)
        return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, P(*spec)))

    return jax.tree.map(one, tree)

