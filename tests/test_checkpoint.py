"""Tests of jaxprior.core.checkpoint: bit-exact save/resume of a whole train state and clear failures."""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import subprocess
import sys
import textwrap

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
import pytest

from jaxprior.core.checkpoint import (
    CheckpointError,
    CheckpointNotFoundError,
    Checkpointer,
    CorruptCheckpointError,
    IncompatibleStateError,
    InvalidCheckpointInputError,
)


@flax.struct.dataclass
class ObsNorm:
    mean: jax.Array
    var: jax.Array
    count: jax.Array


@flax.struct.dataclass
class TrainState:
    params: dict
    opt_state: optax.OptState
    key: jax.Array  # raw uint32 PRNG key
    env_keys: jax.Array  # typed keys
    step: jax.Array
    done: jax.Array
    obs_norm: ObsNorm
    replay: dict  # numpy arrays, as a host replay buffer would hold
    episodes: int  # Python number


def make_state(seed: int = 0) -> TrainState:
    rng = np.random.default_rng(seed)
    kernel = rng.standard_normal((6, 8)).astype(np.float32)
    kernel[0, :4] = [np.nan, np.inf, -np.inf, -0.0]  # special values must survive bit for bit
    params = {
        "dense_0": {"kernel": jnp.asarray(kernel), "bias": jnp.asarray(rng.standard_normal(8), jnp.bfloat16)},
        "head": {"w": jnp.asarray(rng.standard_normal((8, 3)), jnp.float32)},
    }
    tx = optax.adam(1e-3)
    opt_state = tx.init(params)
    grads = jax.tree.map(lambda p: jnp.ones_like(p) * 0.5, params)
    _, opt_state = tx.update(grads, opt_state, params)  # mu, nu non-zero, count == 1
    return TrainState(
        params=params,
        opt_state=opt_state,
        key=jax.random.PRNGKey(seed + 11),
        env_keys=jax.random.split(jax.random.key(seed + 3), 4),
        step=jnp.asarray(1000 + seed, jnp.int32),
        done=jnp.asarray(rng.random(5) > 0.5),
        obs_norm=ObsNorm(
            mean=jnp.asarray(rng.standard_normal(4), jnp.float32),
            var=jnp.asarray(rng.random(4) + 0.1, jnp.float32),
            count=jnp.asarray(12.5, jnp.float32),
        ),
        replay={
            "obs": rng.integers(0, 255, (7, 2, 2), dtype=np.uint8),
            "idx": np.arange(7, dtype=np.int64) * (seed + 1),
            "empty": np.zeros((0, 3), np.float32),
            "ptr": np.int32(5 + seed),
        },
        episodes=42 + seed,
    )


def zeros_like_state(state: TrainState) -> TrainState:
    def zero(x):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.split(jax.random.key(0), x.shape[0])
        if isinstance(x, np.generic):
            return type(x)(0)
        if isinstance(x, (np.ndarray, jax.Array)):
            return x * 0 if x.dtype != np.bool_ else x & False
        return type(x)(0)

    return jax.tree.map(zero, state)


def raw_bytes(x) -> tuple[str, tuple[int, ...], bytes]:
    if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        return (str(x.dtype), x.shape, np.asarray(jax.random.key_data(x)).tobytes())
    a = np.asarray(x)
    return (a.dtype.name, a.shape, np.ascontiguousarray(a).reshape(-1).view(np.uint8).tobytes())


def assert_bit_exact(restored, expected):
    assert jax.tree.structure(restored) == jax.tree.structure(expected)
    got = jax.tree_util.tree_leaves_with_path(restored)
    want = jax.tree_util.tree_leaves_with_path(expected)
    for (path, a), (_, b) in zip(got, want):
        assert raw_bytes(a) == raw_bytes(b), jax.tree_util.keystr(path)


@pytest.fixture(scope="module")
def state() -> TrainState:
    return make_state(0)


@pytest.fixture(scope="module")
def saved(tmp_path_factory, state):
    """A directory holding step 5 of ``state``; tests copy it before damaging anything."""
    root = tmp_path_factory.mktemp("saved")
    with Checkpointer(root) as ckpt:
        ckpt.save(5, state, metadata={"config": {"hidden": 8}})
    return root


def test_roundtrip_is_bit_exact_and_rebuilds_target_structure(tmp_path, state):
    with Checkpointer(tmp_path / "run") as ckpt:
        path = ckpt.save(3, state, metadata={"config": {"lr": 1e-3}})
        assert path == tmp_path / "run" / "3" and path.is_dir()

        restored, meta = ckpt.restore(zeros_like_state(state))
        assert_bit_exact(restored, state)
        assert isinstance(restored, TrainState) and isinstance(restored.obs_norm, ObsNorm)
        assert isinstance(restored.opt_state[0], optax.ScaleByAdamState)
        assert int(restored.opt_state[0].count) == 1
        assert isinstance(restored.params["dense_0"]["kernel"], jax.Array)
        assert isinstance(restored.replay["obs"], np.ndarray)
        assert isinstance(restored.replay["ptr"], np.int32)
        assert type(restored.episodes) is int and restored.episodes == 42
        assert restored.replay["empty"].shape == (0, 3)
        assert meta["step"] == 3

        # An abstract target restores the same values; the Python int is a weakly typed int32 there
        # (as jax.eval_shape makes it), which the Checkpointer accepts.
        def abstract_leaf(x):
            if isinstance(x, int):
                return jax.ShapeDtypeStruct((), jnp.int32, weak_type=True)
            return jax.ShapeDtypeStruct(np.shape(x), x.dtype)

        abstract = jax.tree.map(abstract_leaf, state)
        restored_abstract, _ = ckpt.restore(abstract)
        assert jax.tree.structure(restored_abstract) == jax.tree.structure(state)
        for a, b in zip(jax.tree.leaves(restored_abstract), jax.tree.leaves(restored)):
            if jax.dtypes.issubdtype(getattr(a, "dtype", np.float32), jax.dtypes.prng_key):
                a, b = jax.random.key_data(a), jax.random.key_data(b)
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert restored_abstract.episodes.dtype == jnp.int32
        assert restored_abstract.params["dense_0"]["bias"].dtype == jnp.bfloat16
        # jax.eval_shape turns the numpy int64 buffer into int32 (x64 off): a real dtype change.
        with pytest.raises(IncompatibleStateError, match=r"replay/idx: expected int32\[7\], found int64"):
            ckpt.restore(jax.eval_shape(lambda: state))

        # The restored keys continue the same random stream as the originals.
        np.testing.assert_array_equal(
            jax.random.uniform(restored.key, (3,)), jax.random.uniform(state.key, (3,))
        )


def test_metadata_is_stored_with_step_and_versions(tmp_path, state):
    config = {"model": {"layers": 2, "widths": (8, 8)}, "lr": 3e-4}
    with Checkpointer(tmp_path) as ckpt:
        ckpt.save(1, state, metadata={"config": config, "user": {"note": "first"}})
        ckpt.save(2, state, metadata={"config": config, "user": {"note": "second"}})
        meta = ckpt.restore_metadata()
        older = ckpt.restore_metadata(1)
    assert meta["step"] == 2 and older["step"] == 1
    assert meta["user"] == {"note": "second"} and older["user"] == {"note": "first"}
    assert meta["config"] == {"model": {"layers": 2, "widths": [8, 8]}, "lr": 3e-4}  # JSON: tuple -> list
    assert meta["versions"]["jax"] == jax.__version__
    assert "orbax-checkpoint" in meta["versions"] and "jaxprior" in meta["versions"]
    assert meta["checkpoint_path"] == str(tmp_path / "2")
    assert meta["saved_at"].endswith("+00:00")


def test_bad_inputs_raise_named_errors(tmp_path, state):
    with Checkpointer(tmp_path) as ckpt:
        with pytest.raises(InvalidCheckpointInputError, match=r"reserved.*'step'"):
            ckpt.save(1, state, metadata={"step": 1})
        with pytest.raises(ValueError, match=r"metadata\['config'\]\['fn'\].*not JSON"):
            ckpt.save(1, state, metadata={"config": {"fn": object()}})
        with pytest.raises(InvalidCheckpointInputError, match=r"leaf 'params/name' is a builtins.str"):
            ckpt.save(1, {"params": {"name": "abc", "w": jnp.ones(2)}})
        with pytest.raises(InvalidCheckpointInputError, match="non-negative integer"):
            ckpt.save(-1, state)
        with pytest.raises(InvalidCheckpointInputError, match="non-negative integer"):
            ckpt.save(True, state)
        assert ckpt.all_steps() == []  # none of the refused saves wrote anything
        ckpt.save(np.int64(4), state)  # numpy / jax integer steps are fine
        ckpt.save(jnp.asarray(6), state)
        assert ckpt.all_steps() == [4, 6]
    with pytest.raises(InvalidCheckpointInputError, match="max_to_keep"):
        Checkpointer(tmp_path, max_to_keep=0)
    ckpt.close()  # closing twice is harmless
    with pytest.raises(CheckpointError, match="closed"):
        ckpt.latest_step()


def test_steps_increase_and_max_to_keep_collects_old_ones(tmp_path, state):
    def at(step):
        return state.replace(step=jnp.asarray(step, jnp.int32))

    with Checkpointer(tmp_path, max_to_keep=2) as ckpt:
        for step in (10, 20, 30, 40):
            ckpt.save(step, at(step))
        assert ckpt.all_steps() == [30, 40] and ckpt.latest_step() == 40
        assert sorted(os.listdir(tmp_path)) == ["30", "40"]  # old steps deleted from disk, no leftovers
        latest, meta = ckpt.restore(state)
        assert int(latest.step) == 40 and meta["step"] == 40
        older, _ = ckpt.restore(state, step=30)
        assert int(older.step) == 30
        for bad in (40, 35):
            with pytest.raises(CheckpointError, match=r"latest checkpoint is step 40 and steps must"):
                ckpt.save(bad, at(bad))
    with Checkpointer(tmp_path, max_to_keep=None) as again:  # a new process sees the same steps
        assert again.all_steps() == [30, 40]
        for step in (50, 60, 70):
            again.save(step, at(step))
        assert again.all_steps() == [30, 40, 50, 60, 70]


def test_no_checkpoint_found(tmp_path, state):
    missing = tmp_path / "does_not_exist"
    with Checkpointer(missing, create=False) as ckpt:
        assert ckpt.latest_step() is None and ckpt.all_steps() == []
        with pytest.raises(CheckpointNotFoundError, match=f"no checkpoint found in {missing}"):
            ckpt.restore(state)
        with pytest.raises(CheckpointNotFoundError, match="no checkpoint found"):
            ckpt.restore_metadata()
        with pytest.raises(CheckpointError, match=f"{missing} does not exist"):
            ckpt.save(1, state)
    assert not missing.exists()
    empty = tmp_path / "empty"
    with Checkpointer(empty) as ckpt:
        assert empty.is_dir()
        with pytest.raises(CheckpointNotFoundError, match=f"no checkpoint found in {empty}"):
            ckpt.restore(state)


def test_missing_step_lists_existing_steps(tmp_path, state):
    with Checkpointer(tmp_path) as ckpt:
        ckpt.save(1, state)
        ckpt.save(2, state)
        with pytest.raises(CheckpointNotFoundError, match=r"no checkpoint for step 7 .*exist are \[1, 2\]"):
            ckpt.restore(state, step=7)
        with pytest.raises(CheckpointNotFoundError, match=r"\[1, 2\]"):
            ckpt.restore_metadata(step=3)


def test_incompatible_target_names_every_leaf(saved, state):
    params = dict(state.params)
    params["dense_0"] = {
        "kernel": jnp.zeros((6, 9), jnp.float32),  # other shape
        "bias": jnp.zeros(8, jnp.float32),  # other dtype
    }
    params["dense_1"] = {"kernel": jnp.zeros((2, 2))}  # not in the checkpoint
    del params["head"]  # in the checkpoint, not in the target
    target = state.replace(params=params, key=jax.random.key(0))  # typed key where a raw key was saved
    with Checkpointer(saved) as ckpt:
        with pytest.raises(IncompatibleStateError) as info:
            ckpt.restore(target)
    message = str(info.value)
    assert str(saved / "5") in message
    assert "params/dense_0/kernel: expected float32[6, 9], found float32[6, 8]" in message
    assert "params/dense_0/bias: expected float32[8], found bfloat16[8]" in message
    assert "params/dense_1/kernel: expected float32[2, 2], not in the checkpoint" in message
    assert "params/head/w: found float32[8, 3] in the checkpoint, not in the target" in message
    assert "key: expected key<fry>[], found uint32[2]" in message
    assert "5 with another shape or dtype" not in message and "3 with another shape or dtype" in message
    # Optimizer moments are named by their optax state path.
    adam = state.opt_state[0]
    short_mu = {**adam.mu, "head": {"w": adam.mu["head"]["w"][:2]}}
    target = state.replace(opt_state=(adam._replace(mu=short_mu), *state.opt_state[1:]))
    with Checkpointer(saved) as ckpt:
        expected = r"opt_state/0/mu/head/w: expected float32\[2, 3\], found float32\[8, 3\]"
        with pytest.raises(IncompatibleStateError, match=expected):
            ckpt.restore(target)


def _copy_step(saved: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    shutil.copytree(saved, dest)
    return dest


# orbax's read path, when it fails, leaves callbacks for an event loop it already closed; pytest
# reports them as "unraisable" warnings. They are orbax's noise, not a failure of these tests.
_ORBAX_FAILURE_NOISE = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@_ORBAX_FAILURE_NOISE
def test_corrupted_files_never_pass_silently(saved, state, tmp_path):
    step_dir = saved / "5"
    files = sorted(p.relative_to(step_dir) for p in step_dir.rglob("*") if p.is_file())
    assert len(files) > 5
    detected = 0
    for n, rel in enumerate(files):
        for mode in ("truncate", "garbage"):
            root = _copy_step(saved, tmp_path / f"c{n}_{mode}")
            target = root / "5" / rel
            data = target.read_bytes()
            rng = np.random.default_rng(n)
            if mode == "truncate":
                target.write_bytes(data[: len(data) // 2])
            else:
                target.write_bytes(rng.integers(0, 256, max(len(data), 1), dtype=np.uint8).tobytes())
            try:
                with Checkpointer(root) as ckpt:
                    restored, meta = ckpt.restore(zeros_like_state(state))
            except CheckpointError as err:  # never a raw tensorstore/json error
                assert isinstance(err, (CorruptCheckpointError, CheckpointNotFoundError)), (rel, mode, err)
                assert str(root) in str(err), (rel, mode, err)
                detected += 1
            else:  # a file orbax does not read: the state must still be the saved one
                assert_bit_exact(restored, state)
                assert meta["config"] == {"hidden": 8}
    assert detected >= 8  # index, meta, the array store's metadata and data files are all checked


@_ORBAX_FAILURE_NOISE
def test_flipped_byte_in_array_data_is_detected(saved, state, tmp_path):
    # With a single bit changed inside an array's bytes orbax itself restores the damaged array
    # without complaint; the per-leaf CRC recorded at save time must catch it. (Each case gets its own
    # copy: tensorstore caches file contents by path within a process.)
    step_dir = saved / "5" / "state"
    data_files = sorted(
        p.relative_to(step_dir) for p in step_dir.rglob("*") if p.is_file() and p.parent.name == "d"
    )
    assert data_files
    sizes = {rel: (step_dir / rel).stat().st_size for rel in data_files}
    outcomes = {}
    for n, rel in enumerate(data_files):
        root = _copy_step(saved, tmp_path / f"flip{n}")
        path = root / "5" / "state" / rel
        damaged = bytearray(path.read_bytes())
        damaged[len(damaged) // 2] ^= 0x01
        path.write_bytes(bytes(damaged))
        try:
            with Checkpointer(root) as ckpt:
                restored, _ = ckpt.restore(state)
        except CorruptCheckpointError as err:
            assert str(root / "5") in str(err)
            outcomes[rel] = "detected"
        else:
            assert_bit_exact(restored, state)  # the flipped byte was in a file that is not read
            outcomes[rel] = "unused"
    # The biggest data file that restore reads holds the array bytes. Files under ocdbt.process_*/ are
    # per-process staging copies that a restore does not read (flips there come out "unused"); when the
    # save happens to leave one of them bigger than the merged file, it must not be the one checked.
    read = [rel for rel in data_files if not str(rel).startswith("ocdbt.process_")] or data_files
    biggest = max(read, key=sizes.get)
    assert outcomes[biggest] == "detected", outcomes
    assert "detected" in outcomes.values()


def test_damaged_metadata_gives_checkpoint_error(saved, tmp_path):
    root = _copy_step(saved, tmp_path / "meta")
    (root / "5" / "meta" / "metadata").write_text('{"step": 5, "conf')
    with Checkpointer(root) as ckpt:
        with pytest.raises(CorruptCheckpointError, match=f"{root / '5'}.*'meta'"):
            ckpt.restore_metadata()


def test_interrupted_save_never_becomes_latest(tmp_path, state, monkeypatch):
    written_into = []

    async def crash_midway(self, x, directory):
        written_into.append(pathlib.Path(directory))
        (directory / "metadata").write_text(json.dumps(x)[:10])  # half-written file, then the crash
        raise OSError("disk full")

    with Checkpointer(tmp_path) as ckpt:
        ckpt.save(1, state)
        with monkeypatch.context() as patch:
            patch.setattr(ocp.handlers.JsonCheckpointHandler, "_save_fn", crash_midway)
            failed = f"(?s)saving checkpoint {tmp_path / '2'} failed.*disk full"
            with pytest.raises(CheckpointError, match=failed):
                ckpt.save(2, make_state(1))
        # The crash happened while writing into a temporary directory, not into the step directory ...
        assert written_into and all(".orbax-checkpoint-tmp" in str(p) for p in written_into)
        assert ckpt.latest_step() == 1 and ckpt.all_steps() == [1]
        assert sorted(os.listdir(tmp_path)) == ["1"]  # ... which the failed save removed again
        restored, meta = ckpt.restore(state)
        assert_bit_exact(restored, state)
        assert meta["step"] == 1
        ckpt.save(2, make_state(1))  # the same step can be written once the failure is gone
        restored, _ = ckpt.restore(state)
        assert_bit_exact(restored, make_state(1))

    # A process killed mid-save leaves "<step>.orbax-checkpoint-tmp": even with complete-looking
    # contents it is never listed as a step, and the next save clears it away.
    shutil.copytree(tmp_path / "2", tmp_path / "3.orbax-checkpoint-tmp")
    with Checkpointer(tmp_path) as again:
        assert again.all_steps() == [1, 2] and again.latest_step() == 2
        with pytest.raises(CheckpointNotFoundError, match=r"\[1, 2\]"):
            again.restore(state, step=3)
        again.save(3, state)
        assert sorted(os.listdir(tmp_path)) == ["1", "2", "3"]
        restored, _ = again.restore(state)
        assert_bit_exact(restored, state)


_SHARDED_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
    from jaxprior.core.checkpoint import Checkpointer

    assert len(jax.devices()) == 4, jax.devices()
    mesh = Mesh(np.array(jax.devices()), ("env",))
    split, replicated = NamedSharding(mesh, P("env")), NamedSharding(mesh, P())
    x = jax.device_put(jnp.arange(32.0).reshape(8, 4), split)
    keys = jax.device_put(jax.random.split(jax.random.key(0), 8), split)
    state = {"x": x, "y": jax.device_put(jnp.ones(3), replicated), "keys": keys}
    out = {}
    with Checkpointer(sys.argv[1]) as ckpt:
        ckpt.save(1, state)
        same, _ = ckpt.restore(state)
        out["same_sharding"] = same["x"].sharding == split and same["keys"].sharding == split
        out["same_values"] = bool((np.asarray(same["x"]) == np.asarray(x)).all()) and bool(
            (np.asarray(jax.random.key_data(same["keys"])) == np.asarray(jax.random.key_data(keys))).all())
        moved_target = {"x": jax.ShapeDtypeStruct((8, 4), jnp.float32, sharding=replicated),
                        "y": jax.ShapeDtypeStruct((3,), jnp.float32, sharding=replicated),
                        "keys": keys}
        moved, _ = ckpt.restore(moved_target)
        out["moved_sharding"] = moved["x"].sharding == replicated
        out["moved_values"] = bool((np.asarray(moved["x"]) == np.asarray(x)).all())
        plain, _ = ckpt.restore(jax.tree.map(lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype), state))
        out["default_device"] = all(plain[k].devices() == {jax.devices()[0]} for k in ("x", "y"))
    print("RESULT" + json.dumps(out))
    """
)


def test_restore_onto_target_sharding_with_four_devices(tmp_path):
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4").strip()
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-c", _SHARDED_SCRIPT, str(tmp_path / "sharded")],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")][-1]
    out = json.loads(line[len("RESULT"):])
    assert out["same_sharding"] and out["same_values"]
    assert out["moved_sharding"] and out["moved_values"]
    assert out["default_device"]


def test_the_closed_loop_filter_drops_only_asyncios_closed_loop_callbacks(monkeypatch):
    """A damaged array leaves tensorstore callbacks scheduling onto orbax's closed event loop; their unraisable
    ``RuntimeError('Event loop is closed')`` is dropped, any other unraisable exception still reaches the hook."""
    import asyncio
    import sys
    import types

    from jaxprior.core import checkpoint

    passed = []
    monkeypatch.setattr(sys, "unraisablehook", passed.append)
    checkpoint._quiet_closed_loop_callbacks()
    checkpoint._quiet_closed_loop_callbacks()  # installed once
    loop = asyncio.new_event_loop()
    loop.close()
    try:
        loop.call_soon_threadsafe(print)
    except RuntimeError as err:
        closed = types.SimpleNamespace(exc_value=err, exc_traceback=err.__traceback__)
    other = RuntimeError("Event loop is closed")  # the same text, not raised by asyncio
    sys.unraisablehook(closed)
    sys.unraisablehook(types.SimpleNamespace(exc_value=other, exc_traceback=None))
    assert [u.exc_value for u in passed] == [other]


def test_a_checkpoint_file_round_trips_and_refuses_damage_with_the_checkpoint_errors(tmp_path):
    """``save_file`` / ``load_file``: one checkpoint in one .npz (the reward prior's format), the same index, CRC-32
    and error classes as a Checkpointer step; a file of the earlier prior layout is still read, with its checks."""
    import zlib

    from jaxprior.core.checkpoint import load_file, save_file

    tree = {"net": {"kernel": np.arange(12, dtype=np.float32).reshape(3, 4), "empty": np.zeros((0, 2))},
            "count": np.int32(7)}
    path = save_file(tmp_path / "p.npz", tree, {"kind": "test"})
    loaded, meta = load_file(path)
    assert meta["kind"] == "test" and "versions" in meta and not (tmp_path / "p.npz.tmp").exists()
    np.testing.assert_array_equal(loaded["net"]["kernel"], tree["net"]["kernel"])
    assert loaded["net"]["empty"].shape == (0, 2) and loaded["count"] == 7 and loaded["count"].dtype == np.int32
    with pytest.raises(CheckpointNotFoundError, match="no checkpoint file"):
        load_file(tmp_path / "missing.npz")
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptCheckpointError, match=f"checkpoint file {tmp_path / 'cut.npz'} is corrupted"):
        load_file(tmp_path / "cut.npz")
    # an array whose stored bytes changed (the zip's own CRC rewritten too): caught by the index's CRC-32
    kernel = np.arange(12, dtype=np.float32).reshape(3, 4)
    index = json.loads(np.load(path)["__index__"].tobytes())
    with open(tmp_path / "edited.npz", "wb") as f:
        np.savez(f, __index__=np.frombuffer(json.dumps(index).encode(), np.uint8),
                 __meta__=np.load(path)["__meta__"], **{"a:net.kernel": kernel + 1, "a:count": np.int32(7)})
    with pytest.raises(CorruptCheckpointError, match="net/kernel: bytes differ from the checksum"):
        load_file(tmp_path / "edited.npz")
    np.savez(tmp_path / "foreign.npz", x=np.ones(2))
    with pytest.raises(CorruptCheckpointError, match="not written by jaxprior"):
        load_file(tmp_path / "foreign.npz")
    # the earlier prior layout (every prior.npz written before this format): read, checked the same way
    flat = {"net/kernel": kernel, "count": np.asarray(np.int32(7))}
    arrays = {k: {"shape": list(v.shape), "dtype": v.dtype.name, "crc32": zlib.crc32(v.reshape(-1).view(np.uint8))}
              for k, v in flat.items()}
    header = json.dumps({"format": "jaxprior-reward-params/1", "arrays": arrays, "meta": {"kind": "old"}})
    for name, stored in (("old.npz", kernel), ("old-damaged.npz", kernel * 2)):
        with open(tmp_path / name, "wb") as f:
            np.savez(f, __meta__=np.frombuffer(header.encode(), np.uint8), **{"a:net/kernel": stored,
                                                                              "a:count": flat["count"]})
    old, meta = load_file(tmp_path / "old.npz")
    assert meta == {"kind": "old"} and old["count"] == 7
    np.testing.assert_array_equal(old["net"]["kernel"], kernel)
    with pytest.raises(CorruptCheckpointError, match="net/kernel: bytes differ from the checksum"):
        load_file(tmp_path / "old-damaged.npz")
