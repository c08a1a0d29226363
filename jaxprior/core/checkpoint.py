"""Save and resume the WHOLE train state with orbax-checkpoint (docs/ARCHITECTURE.md).

Every training loop of jaxprior (PPO of thesis ch. 2, DART of ch. 3, STRIDE of ch. 4) runs as compiled
chunks; between two chunks the host hands the complete state to :class:`Checkpointer` so that a run can
be stopped and resumed without changing its result. "Complete" means every pytree leaf: network
parameters, optimizer moments, PRNG keys (raw ``uint32`` or typed ``jax.random.key``), counters, the
running observation statistics, the environment state and replay buffers. JSON metadata (the config,
library versions, the step, free user info) travels with it so that the run driver can refuse to resume a run
under another config (:func:`jaxprior.core.config.compatible`).

This module is infrastructure; it implements no thesis equation. Design choices, each for a reason:

* **Layout on disk.** A checkpoint is an orbax step directory ``<directory>/<step>/`` with three items:
  ``state`` (the arrays, a *flat* mapping written by orbax's PyTree handler), ``index`` (JSON: for each
  leaf its pytree path such as ``params/dense_0/kernel``, shape, dtype and a CRC-32 of its bytes) and
  ``meta`` (the JSON metadata). Storing a flat mapping keyed by sanitised paths, instead of the user's
  tree, keeps orbax free of custom node types (flax dataclasses, optax named tuples) and of odd keys;
  the restored tree is rebuilt from the *target*'s structure, so it is exactly the target's type.
* **Host arrays.** Leaves are copied to host (``jax.device_get``) before writing, so a checkpoint does not
  depend on the device count or sharding it was saved from: it restores onto the target's sharding
  (taken from the target leaves) or, for targets without one, onto the default device.
* **Integrity.** orbax/tensorstore does not detect a flipped byte inside a data file (checked with
  orbax-checkpoint 0.12.13: the damaged array is restored silently). Hence the CRC-32 per leaf, checked
  on every restore; every read failure is turned into :class:`CorruptCheckpointError` naming the path.
* **Atomicity.** orbax writes into ``<step>.orbax-checkpoint-tmp`` and renames it when complete; an
  interrupted save therefore never shows up as a step, and leftovers are removed when the next writing
  :class:`Checkpointer` opens the directory. Saves are synchronous (the call returns once written).
* **Zero-size leaves** (orbax refuses to write them) are described in ``index`` only and rebuilt empty.
* **Steps increase strictly**, as in orbax: saving a step at or below the latest one is an error, never
  a silent skip, so a resumed run cannot lose a checkpoint without noticing.

Single-process use is the target; arrays sharded over the local devices are fine, arrays spanning
several processes are not supported (``jax.device_get`` cannot gather them).
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib.metadata
import json
import math
import operator
import pathlib
import platform
import re
import shutil
import sys
import threading
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

__all__ = [
    "CheckpointError",
    "CheckpointNotFoundError",
    "IncompatibleStateError",
    "CorruptCheckpointError",
    "InvalidCheckpointInputError",
    "Checkpointer",
    "save_file",
    "load_file",
    "RESERVED_METADATA_KEYS",
]

FORMAT = "jaxprior-checkpoint/1"
"""Tag written into every ``index`` item; a directory without it was not written by this module."""

RESERVED_METADATA_KEYS = ("step", "saved_at", "versions", "checkpoint_path")
"""Keys that :meth:`Checkpointer.save` fills in itself; user metadata may not use them."""

_STATE_ITEM = "state"
_INDEX_ITEM = "index"
_META_ITEM = "meta"
_ITEM_NAMES = (_STATE_ITEM, _INDEX_ITEM, _META_ITEM)
_ORBAX_TMP_SUFFIX = ".orbax-checkpoint-tmp"  # orbax names an unfinished step "<step>.orbax-checkpoint-tmp..."
_WRITER_JOIN_TIMEOUT_S = 60.0  # how long a failed save waits for orbax's remaining writer threads
_MAX_LISTED = 25  # problems listed one per line in an error message before "... and N more"
_VERSION_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "orbax-checkpoint", "numpy")


# ----------------------------------------------------------------------------------------------------
# Errors
# ----------------------------------------------------------------------------------------------------


class CheckpointError(RuntimeError):
    """Base class of every failure raised by this module; the message names the checkpoint path."""


class CheckpointNotFoundError(CheckpointError):
    """The directory holds no checkpoint, or not the requested step."""


class IncompatibleStateError(CheckpointError):
    """The saved state does not have the target's tree structure, shapes or dtypes."""


class CorruptCheckpointError(CheckpointError):
    """Files of a saved checkpoint are missing, truncated or damaged."""


class InvalidCheckpointInputError(CheckpointError, ValueError):
    """An argument cannot be checkpointed (a leaf that is not an array, metadata that is not JSON, ...).

    It is also a ``ValueError``, the error for bad arguments at module boundaries in jaxprior.
    """


# ----------------------------------------------------------------------------------------------------
# Leaves: paths, descriptions, host copies
# ----------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _LeafSpec:
    """What a leaf is, as stored in ``index``: ``shape``/``dtype`` of the leaf as the user sees it."""

    path: str
    shape: tuple[int, ...]
    dtype: str  # numpy dtype name ("float32", "bfloat16") or a typed PRNG key dtype ("key<fry>")
    kind: str  # "array" or "prng_key" (typed key, stored as its uint32 key data)
    weak: bool = False  # a Python number or a weakly typed jax value: its dtype is only a default

    def describe(self) -> str:
        return f"{self.dtype}{list(self.shape)}"


def _path_component(entry: Any) -> str:
    if isinstance(entry, jax.tree_util.DictKey):
        return str(entry.key)
    if isinstance(entry, jax.tree_util.GetAttrKey):
        return str(entry.name)
    if isinstance(entry, jax.tree_util.SequenceKey):
        return str(entry.idx)
    if isinstance(entry, jax.tree_util.FlattenedIndexKey):
        return str(entry.key)
    return str(entry)


def _path_str(path: Sequence[Any]) -> str:
    """``('params', 'dense_0', 'kernel')`` -> ``"params/dense_0/kernel"``; the root leaf is ``"<root>"``."""
    if not path:
        return "<root>"
    return "/".join(_path_component(entry) for entry in path)


def _is_prng_key_dtype(dtype: Any) -> bool:
    return jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _flatten(tree: Any, what: str) -> tuple[list[tuple[str, Any]], Any]:
    """Flattens ``tree`` into ``[(path string, leaf)]`` and its treedef; paths must be unique."""
    with_path, treedef = jax.tree_util.tree_flatten_with_path(tree)
    leaves = [(_path_str(path), leaf) for path, leaf in with_path]
    seen: dict[str, int] = {}
    for name, _ in leaves:
        seen[name] = seen.get(name, 0) + 1
    clashes = sorted(name for name, count in seen.items() if count > 1)
    if clashes:
        raise InvalidCheckpointInputError(
            f"{what}: several leaves have the same path {clashes} (e.g. dict keys 1 and '1', or a key "
            "containing '/'); rename them so that every leaf path is unique"
        )
    return leaves, treedef


def _spec_of(path: str, leaf: Any, *, what: str, allow_abstract: bool) -> _LeafSpec:
    """Describes one leaf; raises for leaves that are not arrays or numbers."""
    if isinstance(leaf, jax.ShapeDtypeStruct):
        if not allow_abstract:
            raise InvalidCheckpointInputError(
                f"{what}: leaf {path!r} is a jax.ShapeDtypeStruct; save needs concrete arrays"
            )
        shape, dtype, weak = tuple(leaf.shape), leaf.dtype, bool(getattr(leaf, "weak_type", False))
    elif isinstance(leaf, jax.Array):
        shape, dtype, weak = tuple(leaf.shape), leaf.dtype, bool(getattr(leaf, "weak_type", False))
    elif isinstance(leaf, (np.ndarray, np.generic)):
        shape, dtype, weak = tuple(leaf.shape), leaf.dtype, False
    elif isinstance(leaf, (bool, int, float, complex)):
        value = np.asarray(leaf)
        shape, dtype, weak = (), value.dtype, True
    else:
        raise InvalidCheckpointInputError(
            f"{what}: leaf {path!r} is a {type(leaf).__module__}.{type(leaf).__qualname__}; a checkpointed "
            "state may hold only jax/numpy arrays and numbers (put strings and configs into metadata)"
        )
    if _is_prng_key_dtype(dtype):
        return _LeafSpec(path, shape, str(dtype), "prng_key")
    return _LeafSpec(path, shape, np.dtype(dtype).name, "array", weak)


def _crc32(array: np.ndarray) -> int:
    """CRC-32 of the C-order bytes of ``array`` (independent of how it was sharded)."""
    flat = np.ascontiguousarray(array).reshape(-1)
    return zlib.crc32(flat.view(np.uint8))


def _storage_names(paths: Sequence[str]) -> list[str]:
    """Orbax item keys for the leaves: the path with every character outside ``[A-Za-z0-9_-]`` turned
    into ``.``, made unique with a numeric suffix (the index keeps the real path)."""
    names: list[str] = []
    used: set[str] = set()
    for path in paths:
        base = re.sub(r"[^A-Za-z0-9_\-]", ".", path) or "leaf"
        name, counter = base, 1
        while name in used:
            name = f"{base}~{counter}"
            counter += 1
        used.add(name)
        names.append(name)
    return names


def _to_host(leaves: list[tuple[str, Any]], specs: list[_LeafSpec]) -> list[np.ndarray]:
    """Copies every leaf to a host numpy array (typed keys as their uint32 key data)."""
    device_values = []
    for (path, leaf), spec in zip(leaves, specs):
        if spec.kind == "prng_key":
            leaf = jax.random.key_data(leaf)
        elif not isinstance(leaf, (jax.Array, np.ndarray)):
            leaf = np.asarray(leaf)
        device_values.append(leaf)
    try:
        host = jax.device_get(device_values)
    except Exception:  # find the culprit to name it
        host = []
        for (path, _), value in zip(leaves, device_values):
            try:
                host.append(jax.device_get(value))
            except Exception as err:
                raise InvalidCheckpointInputError(
                    f"state: leaf {path!r} cannot be copied to host ({type(err).__name__}: {err}); "
                    "was it donated/deleted, or does it span several processes?"
                ) from err
    return [np.asarray(value) for value in host]


# ----------------------------------------------------------------------------------------------------
# JSON helpers
# ----------------------------------------------------------------------------------------------------


def _json_roundtrip(value: Any, what: str) -> Any:
    """Returns ``value`` as it reads back from JSON (tuples become lists); names a non-JSON entry."""
    try:
        return json.loads(json.dumps(value))
    except (TypeError, ValueError) as err:
        culprit = _find_non_json(value, what)
        raise InvalidCheckpointInputError(
            f"{culprit or what} is not JSON-serialisable ({err}); store plain dicts, lists, strings, "
            "numbers, booleans and None (dataclasses.asdict(config) for a config dataclass)"
        ) from err


def _find_non_json(value: Any, where: str) -> str | None:
    if isinstance(value, Mapping):
        for key, sub in value.items():
            if not isinstance(key, (str, int, float, bool)) and key is not None:
                return f"{where} key {key!r}"
            found = _find_non_json(sub, f"{where}[{key!r}]")
            if found:
                return found
        return None
    if isinstance(value, (list, tuple)):
        for i, sub in enumerate(value):
            found = _find_non_json(sub, f"{where}[{i}]")
            if found:
                return found
        return None
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return f"{where} (a {type(value).__name__})"
    return None


def _closed_loop_callback(unraisable: Any) -> bool:
    """Whether an unraisable exception is asyncio's ``RuntimeError('Event loop is closed')`` from
    ``call_soon_threadsafe``: tensorstore finishing a read that orbax had already given up on (a damaged array
    failed first and orbax closed its event loop), which has nothing left to report."""
    exc = getattr(unraisable, "exc_value", None)
    if not (isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed"):
        return False
    tb = getattr(unraisable, "exc_traceback", None)
    frames = []
    while tb is not None:
        frames.append((pathlib.Path(tb.tb_frame.f_code.co_filename).name, tb.tb_frame.f_code.co_name))
        tb = tb.tb_next
    return ("base_events.py", "call_soon_threadsafe") in frames


def _quiet_closed_loop_callbacks() -> None:
    """Drop (only) the unraisable exceptions of :func:`_closed_loop_callback` from ``sys.unraisablehook``; every
    other one goes to the hook that was there. Without this a damaged checkpoint's one-line error is buried in
    hundreds of lines of those tracebacks, printed by tensorstore's threads after the read failed."""
    previous = sys.unraisablehook
    if getattr(previous, "jaxprior_closed_loop_filter", False):
        return

    def hook(unraisable: Any) -> None:
        if not _closed_loop_callback(unraisable):
            previous(unraisable)

    hook.jaxprior_closed_loop_filter = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook


def _versions() -> dict[str, str]:
    from jaxprior.core.version import __version__ as jaxprior_version

    versions = {"jaxprior": jaxprior_version, "python": platform.python_version()}
    for package in _VERSION_PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            continue
    return versions


def _short(err: BaseException, limit: int = 300) -> str:
    text = " ".join(str(err).split())
    if len(text) > limit:
        text = text[:limit] + " ..."
    return f"{type(err).__name__}: {text}"


def _list_problems(lines: list[str]) -> str:
    shown = lines[:_MAX_LISTED]
    text = "\n".join(f"  {line}" for line in shown)
    if len(lines) > len(shown):
        text += f"\n  ... and {len(lines) - len(shown)} more"
    return text


# ----------------------------------------------------------------------------------------------------
# Checkpointer
# ----------------------------------------------------------------------------------------------------


class Checkpointer:
    """Saves and restores complete train states under ``directory`` (one sub-directory per step).

    Args:
      directory: where the step directories live.
      max_to_keep: how many of the newest steps to keep (older ones are deleted after each save);
        ``None`` keeps all.
      create: create ``directory`` if it does not exist. With ``create=False`` a missing directory reads
        as "no checkpoint" and saving into it fails; such a reader also leaves an interrupted save's
        leftovers on disk (a writer, ``create=True``, removes them), so reading changes nothing.

    Use it as a context manager or call :meth:`close`.
    """

    def __init__(self, directory: str | pathlib.Path, *, max_to_keep: int | None = 3, create: bool = True):
        if max_to_keep is not None and (
            isinstance(max_to_keep, bool) or not isinstance(max_to_keep, int) or max_to_keep < 1
        ):
            raise InvalidCheckpointInputError(
                f"Checkpointer: max_to_keep must be a positive int or None, got {max_to_keep!r}"
            )
        self._directory = pathlib.Path(directory).expanduser().absolute()
        self._max_to_keep = max_to_keep
        self._create = bool(create)
        self._closed = False
        if self._directory.exists() and not self._directory.is_dir():
            raise CheckpointError(f"checkpoint directory {self._directory} exists but is not a directory")
        if self._create:
            try:
                self._directory.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise CheckpointError(
                    f"cannot create checkpoint directory {self._directory}: {_short(err)}"
                ) from err
        preservation = (
            ocp.checkpoint_managers.LatestN(max_to_keep) if max_to_keep is not None else None
        )
        options = ocp.CheckpointManagerOptions(
            create=False,
            cleanup_tmp_directories=self._create and self._directory.is_dir(),
            enable_async_checkpointing=False,
            preservation_policy=preservation,
        )
        try:
            self._manager = ocp.CheckpointManager(self._directory, options=options, item_names=_ITEM_NAMES)
        except Exception as err:
            raise CheckpointError(
                f"cannot open checkpoint directory {self._directory}: {_short(err)}"
            ) from err

    # -- bookkeeping ----------------------------------------------------------------------------------

    @property
    def directory(self) -> pathlib.Path:
        """The checkpoint root directory (absolute)."""
        return self._directory

    def step_path(self, step: int) -> pathlib.Path:
        """The directory of one step's checkpoint (whether or not it exists)."""
        return self._directory / str(int(step))

    def _check_open(self) -> None:
        if self._closed:
            raise CheckpointError(f"Checkpointer for {self._directory} is closed")

    def all_steps(self) -> list[int]:
        """Steps of the complete checkpoints on disk, ascending (re-read from disk on every call)."""
        self._check_open()
        if not self._directory.is_dir():
            return []
        try:
            self._manager.reload()
            return sorted(int(step) for step in self._manager.all_steps())
        except Exception as err:
            raise CheckpointError(
                f"cannot list the checkpoints in {self._directory}: {_short(err)}"
            ) from err

    def latest_step(self) -> int | None:
        """The newest complete step on disk, or ``None`` when there is none."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def _other_steps_hint(self, damaged: int) -> str:
        """The end of a corrupt-checkpoint message for step ``damaged``: the other steps and the option that picks
        one, or, when it is the only one, that nothing is left to resume from."""
        others = [s for s in self.all_steps() if s != damaged]
        if not others:
            return (f"it is the only checkpoint in {self._directory}, so no other one can replace it (nothing to "
                    "resume from: a run there must start again, in a new --run-dir)")
        return f"resume from another step with --resume-step N (available: {others}), or delete {self._directory}"

    def delete(self, step: int) -> None:
        """Deletes the complete checkpoint ``step`` (e.g. the steps after the one a run is resumed from, which
        would otherwise refuse the run's next saves: steps must increase)."""
        self._check_open()
        step = self._resolve_step(step)
        try:
            self._manager.delete(step)
            self._manager.reload()
        except Exception as err:
            raise CheckpointError(f"cannot delete checkpoint {self.step_path(step)}: {_short(err)}") from err

    def _resolve_step(self, step: int | None) -> int:
        steps = self.all_steps()
        if not steps:
            where = (
                f"{self._directory} (the directory does not exist)"
                if not self._directory.is_dir()
                else str(self._directory)
            )
            raise CheckpointNotFoundError(f"no checkpoint found in {where}")
        if step is None:
            return steps[-1]
        step = _as_step(step)
        if step not in steps:
            raise CheckpointNotFoundError(
                f"no checkpoint for step {step} in {self._directory}; the steps that exist are {steps}"
            )
        return step

    # -- save -----------------------------------------------------------------------------------------

    def save(self, step: int, state: Any, *, metadata: Mapping[str, Any] | None = None) -> pathlib.Path:
        """Writes ``state`` (any pytree of arrays) and JSON ``metadata`` as checkpoint ``step``.

        Blocks until the checkpoint is complete on disk and returns its directory. The write is atomic
        for readers: until it completes, :meth:`latest_step` keeps returning the previous step. The
        stored metadata is ``metadata`` plus ``step``, ``saved_at`` (UTC, ISO 8601) and ``versions``
        (jaxprior, python, jax, flax, optax, orbax, ...); JSON turns tuples into lists.
        """
        self._check_open()
        step = _as_step(step)
        if not self._directory.is_dir():
            raise CheckpointError(
                f"cannot save step {step}: checkpoint directory {self._directory} does not exist "
                "(the Checkpointer was opened with create=False)"
            )
        latest = self.latest_step()
        if latest is not None and step <= latest:
            raise CheckpointError(
                f"cannot save step {step} in {self._directory}: the latest checkpoint is step {latest} and "
                "steps must increase; to roll back, use a new directory or delete the newer step directories"
            )
        user = {} if metadata is None else metadata
        if not isinstance(user, Mapping):
            raise InvalidCheckpointInputError(
                f"save: metadata must be a dict, got a {type(user).__name__}"
            )
        reserved = sorted(set(user) & set(RESERVED_METADATA_KEYS))
        if reserved:
            raise InvalidCheckpointInputError(
                f"save: metadata keys {reserved} are reserved (filled in by the Checkpointer: "
                f"{list(RESERVED_METADATA_KEYS)})"
            )
        user = _json_roundtrip(dict(user), "metadata")

        index, arrays = _index_of(state)
        meta = {
            "step": step,
            "saved_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "versions": _versions(),
            **user,
        }
        items = {_INDEX_ITEM: ocp.args.JsonSave(index), _META_ITEM: ocp.args.JsonSave(meta)}
        if arrays:
            items[_STATE_ITEM] = ocp.args.PyTreeSave(arrays)
        path = self.step_path(step)
        self._remove_leftovers(step)
        threads_before = set(threading.enumerate())
        try:
            saved = self._manager.save(step, args=ocp.args.Composite(**items))
            self._manager.wait_until_finished()
        except Exception as err:
            self._discard_partial_save(step, threads_before)
            raise CheckpointError(
                f"saving checkpoint {path} failed, nothing was committed: {_short(err)}"
            ) from err
        if not saved:
            raise CheckpointError(f"orbax declined to save checkpoint {path} (step {step})")
        return path

    def _remove_leftovers(self, step: int) -> None:
        """Deletes unfinished ``<step>.orbax-checkpoint-tmp...`` directories (only a failed or killed
        save of ``step`` makes them; a Checkpointer is the only writer of its directory)."""
        for leftover in self._directory.glob(f"{step}{_ORBAX_TMP_SUFFIX}*"):
            shutil.rmtree(leftover, ignore_errors=True)

    def _discard_partial_save(self, step: int, threads_before: set[threading.Thread]) -> None:
        """After a failed save, leaves nothing behind: orbax's writer threads of the other items keep
        running after the first error, so they are joined before the temporary directory goes."""
        try:
            self._manager.wait_until_finished()
        except Exception:
            pass  # the save already failed; its error is the one reported
        for thread in threading.enumerate():
            if thread not in threads_before and type(thread).__module__.startswith("orbax"):
                try:
                    thread.join(timeout=_WRITER_JOIN_TIMEOUT_S)
                except Exception:
                    pass  # orbax's threads re-raise their own error on join; the first one is reported
        self._remove_leftovers(step)
        try:
            self._manager.reload()
        except Exception:
            pass

    # -- restore --------------------------------------------------------------------------------------

    def _read_json_item(self, step: int, item: str) -> Any:
        path = self.step_path(step)
        _quiet_closed_loop_callbacks()
        try:
            restored = self._manager.restore(step, args=ocp.args.Composite(**{item: ocp.args.JsonRestore()}))
            value = restored[item]
        except Exception as err:
            raise CorruptCheckpointError(
                f"checkpoint {path} is corrupted or incomplete: its {item!r} record cannot be read "
                f"({_short(err)}); {self._other_steps_hint(step)}"
            ) from err
        if not isinstance(value, dict):
            raise CorruptCheckpointError(
                f"checkpoint {path} is corrupted: its {item!r} record is a {type(value).__name__}, not a dict"
            )
        return value

    def restore_metadata(self, step: int | None = None) -> dict[str, Any]:
        """The JSON metadata of ``step`` (default: the latest), with ``checkpoint_path`` added."""
        self._check_open()
        return self._metadata(self._resolve_step(step))

    def _metadata(self, step: int) -> dict[str, Any]:
        meta = self._read_json_item(step, _META_ITEM)
        if meta.get("step") != step:
            raise CorruptCheckpointError(
                f"checkpoint {self.step_path(step)} is corrupted: its metadata says step "
                f"{meta.get('step')!r}, the directory says step {step}"
            )
        meta["checkpoint_path"] = str(self.step_path(step))
        return meta

    def _read_index(self, step: int) -> dict[str, dict[str, Any]]:
        return _parse_index(self._read_json_item(step, _INDEX_ITEM), self.step_path(step))

    def verify(self, step: int | None = None) -> dict[str, Any]:
        """Reads every array of checkpoint ``step`` (default: the latest) and checks it against the index
        (shape, dtype, CRC-32) without a target state, e.g. to refuse a damaged checkpoint before the program
        that would restore it is built. Returns the metadata; raises :class:`CorruptCheckpointError` (and
        :class:`CheckpointNotFoundError` for a missing step) as :meth:`restore` does."""
        self._check_open()
        step = self._resolve_step(step)
        metadata = self._metadata(step)
        self._read_arrays(step, list(self._read_index(step).values()))
        return metadata

    def _read_arrays(self, step: int, wanted: list[dict[str, Any]]) -> list[np.ndarray]:
        """The host arrays of the index entries ``wanted`` of ``step``, each checked against its CRC-32."""
        path = self.step_path(step)
        _quiet_closed_loop_callbacks()  # a damaged array leaves tensorstore callbacks on a closed loop
        stored = [entry for entry in wanted if math.prod(entry["stored_shape"]) > 0]
        arrays: dict[str, np.ndarray] = {}
        if stored:
            item = {
                entry["name"]: jax.ShapeDtypeStruct(entry["stored_shape"], np.dtype(entry["stored_dtype"]))
                for entry in stored
            }
            restore_args = {
                entry["name"]: ocp.RestoreArgs(restore_type=np.ndarray, dtype=np.dtype(entry["stored_dtype"]))
                for entry in stored
            }
            try:
                restored = self._manager.restore(
                    step,
                    args=ocp.args.Composite(
                        **{_STATE_ITEM: ocp.args.PyTreeRestore(item=item, restore_args=restore_args)}
                    ),
                )
                arrays = dict(restored[_STATE_ITEM])
            except Exception as err:
                raise CorruptCheckpointError(
                    f"checkpoint {path} is corrupted or incomplete: its arrays cannot be read "
                    f"({_short(err)}); {self._other_steps_hint(step)}"
                ) from err

        return _checked_values(wanted, arrays, path, lambda: self._other_steps_hint(step))

    def restore(self, target: Any, *, step: int | None = None) -> tuple[Any, dict[str, Any]]:
        """Restores checkpoint ``step`` (default: the latest) into the structure of ``target``.

        ``target`` is a pytree shaped like the saved state; its leaves may be concrete arrays or
        ``jax.ShapeDtypeStruct`` (e.g. from ``jax.eval_shape``). The result has ``target``'s exact tree
        structure (dataclasses and named tuples rebuilt) and each leaf the target leaf's kind: a jax
        array placed on the target leaf's sharding (a ``ShapeDtypeStruct`` without sharding: the
        default device), a numpy array, a numpy scalar or a Python number. Values are bit-exact.

        Returns:
          ``(state, metadata)`` with ``metadata`` as from :meth:`restore_metadata`.

        Raises:
          CheckpointNotFoundError: no checkpoint, or not ``step``.
          IncompatibleStateError: leaves missing/extra or with another shape/dtype (all are listed).
          CorruptCheckpointError: files missing, truncated or damaged.
        """
        self._check_open()
        step = self._resolve_step(step)
        path = self.step_path(step)
        metadata = self._metadata(step)
        saved = self._read_index(step)

        target_leaves, treedef = _flatten(target, "restore target")
        specs = [_spec_of(p, leaf, what="restore target", allow_abstract=True) for p, leaf in target_leaves]
        _check_compatible(specs, saved, path)

        wanted = [saved[spec.path] for spec in specs]
        values = self._read_arrays(step, wanted)
        leaves = [
            _like_target(value, entry, leaf, path)
            for value, entry, (_, leaf) in zip(values, wanted, target_leaves)
        ]
        return jax.tree_util.tree_unflatten(treedef, leaves), metadata

    # -- lifetime -------------------------------------------------------------------------------------

    def close(self) -> None:
        """Waits for pending work and releases orbax's resources; later calls raise CheckpointError."""
        if self._closed:
            return
        self._closed = True
        try:
            self._manager.close()
        except Exception as err:
            raise CheckpointError(
                f"closing the Checkpointer for {self._directory} failed: {_short(err)}"
            ) from err

    def __enter__(self) -> Checkpointer:
        self._check_open()
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"Checkpointer({str(self._directory)!r}, max_to_keep={self._max_to_keep}, "
            f"create={self._create})"
        )


def _index_of(state: Any) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The ``index`` of a state (``FORMAT`` and, per leaf, its path, storage name, shape, dtype, kind and the CRC-32
    of its host bytes) and its host arrays by storage name (zero-size leaves are described only)."""
    leaves, _ = _flatten(state, "state")
    specs = [_spec_of(path, leaf, what="state", allow_abstract=False) for path, leaf in leaves]
    host = _to_host(leaves, specs)
    names = _storage_names([spec.path for spec in specs])
    index_leaves = []
    arrays: dict[str, np.ndarray] = {}
    for spec, name, value, (_, leaf) in zip(specs, names, host, leaves):
        entry = {
            "path": spec.path,
            "name": name,
            "shape": list(spec.shape),
            "dtype": spec.dtype,
            "kind": spec.kind,
            "weak": spec.weak,
            "stored_shape": list(value.shape),
            "stored_dtype": value.dtype.name,
            "crc32": _crc32(value),
        }
        if spec.kind == "prng_key":
            entry["impl"] = str(jax.random.key_impl(leaf))
        index_leaves.append(entry)
        if value.size > 0:
            arrays[name] = value
    return {"format": FORMAT, "leaves": index_leaves}, arrays


def _parse_index(index: Any, path: pathlib.Path) -> dict[str, dict[str, Any]]:
    """The checked entries of an ``index`` by leaf path; :class:`CorruptCheckpointError` naming ``path`` for
    another format or a malformed entry."""
    if not isinstance(index, Mapping) or index.get("format") != FORMAT:
        found = index.get("format") if isinstance(index, Mapping) else type(index).__name__
        raise CorruptCheckpointError(
            f"checkpoint {path} was not written by jaxprior's Checkpointer (format {found!r}, expected {FORMAT!r})"
        )
    try:
        entries = {}
        for entry in index["leaves"]:
            entry["shape"] = tuple(int(d) for d in entry["shape"])
            entry["stored_shape"] = tuple(int(d) for d in entry["stored_shape"])
            for key in ("path", "name", "dtype", "kind", "stored_dtype"):
                if not isinstance(entry[key], str):
                    raise TypeError(f"{key} is not a string")
            int(entry["crc32"])
            np.dtype(entry["stored_dtype"])
            if entry["kind"] == "array":
                if (entry["shape"], entry["dtype"]) != (entry["stored_shape"], entry["stored_dtype"]):
                    raise ValueError(f"{entry['path']}: stored shape/dtype disagree with the leaf's")
            elif entry["kind"] == "prng_key":
                if not isinstance(entry["impl"], str):
                    raise TypeError(f"{entry['path']}: impl is not a string")
            else:
                raise ValueError(f"{entry['path']}: unknown leaf kind {entry['kind']!r}")
            if entry["path"] in entries:
                raise ValueError(f"leaf {entry['path']!r} is listed twice")
            entries[entry["path"]] = entry
    except (KeyError, TypeError, ValueError) as err:
        raise CorruptCheckpointError(
            f"checkpoint {path} is corrupted: its leaf index is malformed ({_short(err)})"
        ) from err
    return entries


def _checked_values(wanted: list[dict[str, Any]], arrays: Mapping[str, Any], path: pathlib.Path,
                    hint: Any = None) -> list[np.ndarray]:
    """The arrays of the index entries ``wanted`` (by storage name in ``arrays``), each checked against its shape,
    dtype and CRC-32; :class:`CorruptCheckpointError` listing every damaged leaf, then ``hint()`` if given."""
    damaged = []
    values = []
    for entry in wanted:
        shape, dtype = tuple(entry["stored_shape"]), np.dtype(entry["stored_dtype"])
        if math.prod(shape) == 0:
            value = np.zeros(shape, dtype)
        else:
            value = arrays.get(entry["name"])
            if value is None:
                damaged.append(f"{entry['path']}: missing from the array store")
                values.append(None)
                continue
            value = np.asarray(value)
        if value.shape != shape or value.dtype != dtype:
            damaged.append(
                f"{entry['path']}: read {value.dtype.name}{list(value.shape)}, index says "
                f"{dtype.name}{list(shape)}"
            )
        elif _crc32(value) != int(entry["crc32"]):
            damaged.append(f"{entry['path']}: bytes differ from the checksum recorded at save time")
        values.append(value)
    if damaged:
        raise CorruptCheckpointError(
            f"checkpoint {path} is corrupted: {len(damaged)} leaf(s) are damaged\n"
            f"{_list_problems(damaged)}" + (f"\n{hint()}" if hint is not None else "")
        )
    return values


# ----------------------------------------------------------------------------------------------------
# One checkpoint as one file
# ----------------------------------------------------------------------------------------------------

_FILE_INDEX = "__index__"
_FILE_META = "__meta__"
_FILE_ARRAY_PREFIX = "a:"
#: The layout of the reward priors' ``prior.npz`` before it became a checkpoint file (2026-12-25): one ``__meta__``
#: entry (``{"format", "arrays": {path: {shape, dtype, crc32}}, "meta"}``) and the arrays as ``a:<path>``. Such files
#: are still read, with the same checks (the CRC-32 is the same, of the C-order bytes).
_EARLIER_PRIOR_FORMAT = "jaxprior-reward-params/1"


def save_file(path: str | pathlib.Path, tree: Mapping[str, Any], metadata: Mapping[str, Any] | None = None
              ) -> pathlib.Path:
    """Write ``tree`` (nested dicts of arrays) and JSON ``metadata`` as one checkpoint in one ``.npz`` file: the
    ``index`` of a :class:`Checkpointer` step (leaf path, shape, dtype, CRC-32), its metadata (plus ``saved_at``
    and ``versions``) and the arrays; for small frozen models kept as a single file (the reward priors'
    ``prior.npz``). Atomic: written beside ``path`` and renamed. Read with :func:`load_file`."""
    path = pathlib.Path(path)
    if not isinstance(tree, Mapping):
        raise InvalidCheckpointInputError(f"save_file({path}): expected nested dicts of arrays, got {type(tree).__name__}")
    user = _json_roundtrip(dict(metadata or {}), "metadata")
    reserved = sorted(set(user) & set(RESERVED_METADATA_KEYS))
    if reserved:
        raise InvalidCheckpointInputError(f"save_file: metadata keys {reserved} are reserved")
    index, arrays = _index_of(tree)
    meta = {"saved_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "versions": _versions(), **user}
    as_bytes = lambda value: np.frombuffer(json.dumps(value).encode(), np.uint8)  # noqa: E731
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **{_FILE_INDEX: as_bytes(index), _FILE_META: as_bytes(meta)},
                 **{_FILE_ARRAY_PREFIX + name: value for name, value in arrays.items()})
    tmp.replace(path)
    return path


def load_file(path: str | pathlib.Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a file of :func:`save_file`: ``(tree as nested dicts of numpy arrays, metadata)``, every array checked
    against the index (shape, dtype, CRC-32). Files of the reward priors' earlier layout are read too
    (``_EARLIER_PRIOR_FORMAT``). Raises :class:`CheckpointNotFoundError` for a missing file and
    :class:`CorruptCheckpointError` naming the path for a truncated, damaged or foreign one."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointNotFoundError(f"no checkpoint file {path}" + (" (it is a directory)" if path.is_dir() else ""))
    try:
        with np.load(path, allow_pickle=False) as z:
            stored = {k: np.array(z[k]) for k in z.files}
    except Exception as err:  # zipfile, zlib and numpy raise many types for a damaged file
        why = "not an .npz file of arrays" if "pickle" in str(err) else _short(err)
        raise CorruptCheckpointError(f"checkpoint file {path} is corrupted or unreadable ({why})") from err

    def json_entry(key: str) -> Any:
        try:
            return json.loads(stored.pop(key).tobytes().decode())
        except (UnicodeDecodeError, ValueError) as err:
            raise CorruptCheckpointError(f"checkpoint file {path} is corrupted: its {key} entry is not JSON "
                                         f"({_short(err)})") from err

    if _FILE_INDEX in stored:
        index, meta = json_entry(_FILE_INDEX), json_entry(_FILE_META) if _FILE_META in stored else None
    elif _FILE_META in stored:  # the earlier prior layout
        header = json_entry(_FILE_META)
        if not isinstance(header, Mapping) or header.get("format") != _EARLIER_PRIOR_FORMAT:
            found = header.get("format") if isinstance(header, Mapping) else type(header).__name__
            raise CorruptCheckpointError(f"checkpoint file {path} was not written by jaxprior (format {found!r}, "
                                         f"expected {FORMAT!r})")
        try:
            leaves = [{"path": k, "name": k, "shape": v["shape"], "dtype": v["dtype"], "kind": "array",
                       "stored_shape": v["shape"], "stored_dtype": v["dtype"], "crc32": v["crc32"]}
                      for k, v in header["arrays"].items()]
        except (KeyError, TypeError, AttributeError) as err:
            raise CorruptCheckpointError(f"checkpoint file {path} is corrupted: its index is malformed "
                                         f"({_short(err)})") from err
        index, meta = {"format": FORMAT, "leaves": leaves}, header.get("meta", {})
    else:
        raise CorruptCheckpointError(f"checkpoint file {path} was not written by jaxprior (no {_FILE_INDEX} entry)")
    if not isinstance(meta, Mapping):
        raise CorruptCheckpointError(f"checkpoint file {path} is corrupted: its metadata is not a JSON object")
    entries = _parse_index(index, path)
    arrays = {k[len(_FILE_ARRAY_PREFIX):]: v for k, v in stored.items() if k.startswith(_FILE_ARRAY_PREFIX) and v.size}
    listed = {e["name"] for e in entries.values() if math.prod(e["stored_shape"]) > 0}
    if set(arrays) != listed:
        odd = sorted(set(arrays) ^ listed)
        raise CorruptCheckpointError(f"checkpoint file {path} is corrupted: arrays {odd[:_MAX_LISTED]} are listed but "
                                     "absent, or present but unlisted")
    values = _checked_values(list(entries.values()), arrays, path)
    tree: dict[str, Any] = {}
    for entry, value in zip(entries.values(), values):
        if entry["kind"] != "array":
            raise CorruptCheckpointError(f"checkpoint file {path}: leaf {entry['path']!r} is a {entry['kind']}; a "
                                         "checkpoint file holds arrays only")
        node = tree
        *parents, leaf = entry["path"].split("/")
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return tree, dict(meta)


def _as_step(step: Any) -> int:
    """Accepts Python/numpy/jax integer scalars >= 0."""
    value = None
    if not isinstance(step, (bool, np.bool_)):
        try:
            value = operator.index(step)
        except TypeError:
            value = None
    if value is None or value < 0:
        raise InvalidCheckpointInputError(f"step must be a non-negative integer, got {step!r}")
    return value


def _check_compatible(specs: list[_LeafSpec], saved: dict[str, dict[str, Any]], path: pathlib.Path) -> None:
    """Raises IncompatibleStateError listing every missing, extra or differently shaped/typed leaf."""
    target_paths = {spec.path for spec in specs}
    missing = [spec for spec in specs if spec.path not in saved]
    extra = [p for p in saved if p not in target_paths]
    changed = []
    for spec in specs:
        entry = saved.get(spec.path)
        if entry is None:
            continue
        found = _LeafSpec(spec.path, entry["shape"], entry["dtype"], entry["kind"], bool(entry.get("weak")))
        if (found.shape, found.dtype) != (spec.shape, spec.dtype) and not _weak_compatible(spec, found):
            changed.append(f"{spec.path}: expected {spec.describe()}, found {found.describe()}")
    if not (missing or extra or changed):
        return
    lines = [f"{spec.path}: expected {spec.describe()}, not in the checkpoint" for spec in missing]
    lines += [
        f"{p}: found {saved[p]['dtype']}{list(saved[p]['shape'])} in the checkpoint, not in the target"
        for p in sorted(extra)
    ]
    lines += changed
    raise IncompatibleStateError(
        f"checkpoint {path} does not match the target state ({len(missing)} leaf(s) missing from the "
        f"checkpoint, {len(extra)} not in the target, {len(changed)} with another shape or dtype):\n"
        f"{_list_problems(lines)}\n(a different architecture or config? compare metadata['config'] with "
        "jaxprior.core.config.compatible)"
    )


def _same_category(a: np.dtype, b: np.dtype) -> bool:
    integer = ("i", "u")
    return a.kind == b.kind or (a.kind in integer and b.kind in integer)


def _weak_compatible(target: _LeafSpec, found: _LeafSpec) -> bool:
    """A Python number saved as int64 may restore into a weakly typed int32 target and the like: the
    dtype of a Python number (or a weakly typed value) is a default, not a choice of the user. Shapes
    and the number category (bool / integer / float / complex) must still agree."""
    if target.shape != found.shape or target.kind != "array" or found.kind != "array":
        return False
    if not (target.weak or found.weak):
        return False
    return _same_category(np.dtype(target.dtype), np.dtype(found.dtype))


def _cast_weak(value: np.ndarray, dtype: np.dtype, path: str, where: pathlib.Path) -> np.ndarray:
    """Casts a value allowed by :func:`_weak_compatible`; integers must fit the target dtype."""
    cast = value.astype(dtype)
    if dtype.kind in ("i", "u") and not np.array_equal(cast.astype(value.dtype), value):
        raise IncompatibleStateError(
            f"checkpoint {where} does not match the target state:\n  {path}: the saved {value.dtype.name} "
            f"value does not fit the target dtype {dtype.name}"
        )
    return cast


def _target_dtype(leaf: Any) -> np.dtype | None:
    if isinstance(leaf, (jax.Array, jax.ShapeDtypeStruct, np.ndarray, np.generic)):
        return np.dtype(leaf.dtype)
    return None  # Python number: its own type decides


def _like_target(value: np.ndarray, entry: dict[str, Any], leaf: Any, where: pathlib.Path) -> Any:
    """Turns a restored host array into the kind of the target leaf (device, sharding, scalar type)."""
    if entry["kind"] == "prng_key":
        keys = jax.random.wrap_key_data(jnp.asarray(value), impl=entry["impl"])
        sharding = getattr(leaf, "sharding", None)
        return jax.device_put(keys, sharding) if sharding is not None else keys
    dtype = _target_dtype(leaf)
    if dtype is not None and dtype != value.dtype:
        value = _cast_weak(value, dtype, entry["path"], where)
    if isinstance(leaf, jax.Array):
        return jax.device_put(value, leaf.sharding)
    if isinstance(leaf, jax.ShapeDtypeStruct):
        return jax.device_put(value, leaf.sharding) if leaf.sharding is not None else jax.device_put(value)
    if isinstance(leaf, np.ndarray):
        return value
    if isinstance(leaf, np.generic):
        return value[()]
    return type(leaf)(value.item())
