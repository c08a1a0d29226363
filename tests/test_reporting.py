"""Tests for jaxprior.core.reporting: JSONL/CSV/TensorBoard metrics, resume, NaN, plots, progress, Timer."""

from __future__ import annotations

import csv
import io
import json
import math
import struct
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from tensorboardX.proto import event_pb2

from jaxprior.core.reporting import (
    NO_PROGRESS_ENV,
    MetricsLogger,
    Timer,
    format_metrics,
    plot_metrics,
    progress,
    read_metrics,
)


def _csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        table = list(csv.reader(fh))
    return table[0], table[1:]


def _strict_json(line: str):
    """json.loads that fails on the non-standard NaN / Infinity tokens."""

    def reject(token):
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(line, parse_constant=reject)


def _tb_events(tb_dir: Path) -> list[event_pb2.Event]:
    """Decode every TFRecord-framed Event in the run's event files (no TensorBoard install needed).

    Record framing: uint64 length, uint32 masked CRC of the length, payload, uint32 masked CRC.
    """
    events = []
    files = sorted(tb_dir.glob("events.out.tfevents.*"))
    assert files, f"no event file under {tb_dir}"
    for path in files:
        data = path.read_bytes()
        pos = 0
        while pos < len(data):
            (length,) = struct.unpack("<Q", data[pos : pos + 8])
            payload = data[pos + 12 : pos + 12 + length]
            assert len(payload) == length, "truncated TFRecord"
            ev = event_pb2.Event()
            ev.ParseFromString(payload)
            events.append(ev)
            pos += 12 + length + 4
    return events


def _tb_scalars(tb_dir: Path) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for ev in _tb_events(tb_dir):
        for v in ev.summary.value:
            value = v.simple_value if v.HasField("simple_value") else float(v.tensor.float_val[0])
            out.setdefault(v.tag, []).append((ev.step, value))
    return out


def test_jsonl_and_csv_when_a_key_appears_late(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"loss": 1.5, "ret": np.float32(2.0)})
        log.log(1, {"loss": jnp.asarray(0.25), "ret": jnp.asarray([3.0])})  # 0-d and 1-element arrays
        log.log(2, {"ret": 4, "kl": np.asarray(0.125, np.float64)})  # 'loss' missing, 'kl' is new
        log.log(3, {"loss": 0.5, "kl": 0.0625, "ret": True})
        assert log.columns == ["step", "loss", "ret", "kl"]

    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert [_strict_json(x) for x in lines] == [
        {"step": 0, "loss": 1.5, "ret": 2.0},
        {"step": 1, "loss": 0.25, "ret": 3.0},
        {"step": 2, "ret": 4.0, "kl": 0.125},
        {"step": 3, "loss": 0.5, "kl": 0.0625, "ret": 1.0},
    ]
    rows = read_metrics(tmp_path)
    assert rows == read_metrics(tmp_path / "metrics.jsonl")
    assert all(type(r["step"]) is int for r in rows)
    assert all(type(v) is float for r in rows for k, v in r.items() if k != "step")

    header, body = _csv_rows(tmp_path / "metrics.csv")
    assert header == ["step", "loss", "ret", "kl"]
    assert body == [
        ["0", "1.5", "2.0", ""],
        ["1", "0.25", "3.0", ""],
        ["2", "", "4.0", "0.125"],
        ["3", "0.5", "1.0", "0.0625"],
    ]


def test_csv_only_keeps_consistent_columns(tmp_path):
    with MetricsLogger(tmp_path, jsonl=False, tensorboard=False) as log:
        log.log(10, {"a": 1.0})
        log.log(20, {"b": 2.0})
        log.log(30, {"a": 3.0, "b": 4.0})
    assert not (tmp_path / "metrics.jsonl").exists()
    header, body = _csv_rows(tmp_path / "metrics.csv")
    assert header == ["step", "a", "b"]
    assert body == [["10", "1.0", ""], ["20", "", "2.0"], ["30", "3.0", "4.0"]]
    # Resume from the CSV alone.
    with MetricsLogger(tmp_path, jsonl=False, tensorboard=False, resume_step=20) as log:
        log.log(30, {"c": 5.0})
    header, body = _csv_rows(tmp_path / "metrics.csv")
    assert header == ["step", "a", "b", "c"]
    assert body == [["10", "1.0", "", ""], ["20", "", "2.0", ""], ["30", "", "", "5.0"]]


def test_resume_drops_rows_after_resume_step(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        for step in range(5):
            log.log(step * 100, {"x": float(step), **({"late": 9.0} if step == 4 else {})})
    assert [r["step"] for r in read_metrics(tmp_path)] == [0, 100, 200, 300, 400]

    with MetricsLogger(tmp_path, tensorboard=False, resume_step=250) as log:
        # Opening already dropped steps 300 and 400 from both files.
        assert [r["step"] for r in read_metrics(tmp_path)] == [0, 100, 200]
        header, body = _csv_rows(tmp_path / "metrics.csv")
        assert header == ["step", "x"] and [b[0] for b in body] == ["0", "100", "200"]
        log.log(300, {"x": -3.0})

    rows = read_metrics(tmp_path)
    assert rows == [
        {"step": 0, "x": 0.0},
        {"step": 100, "x": 1.0},
        {"step": 200, "x": 2.0},
        {"step": 300, "x": -3.0},
    ]
    _, body = _csv_rows(tmp_path / "metrics.csv")
    assert body == [["0", "0.0"], ["100", "1.0"], ["200", "2.0"], ["300", "-3.0"]]

    # Without resume_step an existing run is appended to, keeping every row.
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(400, {"x": 4.0})
    assert [r["step"] for r in read_metrics(tmp_path)] == [0, 100, 200, 300, 400]
    assert len(_csv_rows(tmp_path / "metrics.csv")[1]) == 5


def test_resume_repairs_a_truncated_last_line(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"x": 1.0})
        log.log(1, {"x": 2.0})
    path = tmp_path / "metrics.jsonl"
    path.write_text(path.read_text() + '{"step": 2, "x": 3')  # a crash mid-write
    assert [r["step"] for r in read_metrics(path)] == [0, 1]
    with MetricsLogger(tmp_path, tensorboard=False, resume_step=1) as log:
        log.log(2, {"x": 5.0})
    assert read_metrics(path) == [{"step": 0, "x": 1.0}, {"step": 1, "x": 2.0}, {"step": 2, "x": 5.0}]


def test_tensorboard_events_contain_the_scalars(tmp_path):
    with MetricsLogger(tmp_path) as log:
        log.log(1, {"train/loss": 0.5, "ret": 10.0})
        log.log(2, {"train/loss": jnp.asarray(0.25)})
    scalars = _tb_scalars(tmp_path / "tb")
    assert scalars["train/loss"] == [(1, 0.5), (2, 0.25)]
    assert scalars["ret"] == [(1, 10.0)]

    # A resumed writer records a purge marker (SessionLog START) at resume_step + 1.
    with MetricsLogger(tmp_path, resume_step=1) as log:
        log.log(2, {"train/loss": 0.75})
    events = _tb_events(tmp_path / "tb")
    starts = [ev.step for ev in events if ev.HasField("session_log") and ev.session_log.status == event_pb2.SessionLog.START]
    assert starts == [2]
    assert (2, 0.75) in _tb_scalars(tmp_path / "tb")["train/loss"]


def test_non_finite_values_round_trip(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"a": float("nan"), "b": float("inf"), "c": -np.inf, "d": jnp.asarray(jnp.nan)})
    line = (tmp_path / "metrics.jsonl").read_text().strip()
    assert _strict_json(line) == {"step": 0, "a": None, "b": "inf", "c": "-inf", "d": None}
    (row,) = read_metrics(tmp_path)
    assert math.isnan(row["a"]) and math.isnan(row["d"])
    assert row["b"] == math.inf and row["c"] == -math.inf
    _, body = _csv_rows(tmp_path / "metrics.csv")
    assert body == [["0", "nan", "inf", "-inf", "nan"]]


def test_log_rejects_bad_input(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        with pytest.raises(ValueError, match=r"'v' must be a scalar .* got shape \(3,\)"):
            log.log(0, {"v": np.zeros(3)})
        with pytest.raises(ValueError, match="reserved"):
            log.log(0, {"step": 1.0})
        with pytest.raises(TypeError, match="'name'"):
            log.log(0, {"name": "hopper"})
        with pytest.raises(TypeError, match="step must be an int"):
            log.log(1.5, {"x": 1.0})
        log.log(np.int64(7), {"x": 1.0})
    assert read_metrics(tmp_path) == [{"step": 7, "x": 1.0}]  # rejected rows left no trace
    with pytest.raises(RuntimeError, match="closed"):
        log.log(8, {"x": 2.0})
    log.close()  # closing twice is harmless


def test_log_traced_from_inside_scan(tmp_path):
    log = MetricsLogger(tmp_path, tensorboard=False)

    @jax.jit
    def run(x0):
        def body(x, t):
            x = x * 2.0
            log.log_traced(t, {"x": x, "half": x / 2})
            return x, None

        return jax.lax.scan(body, x0, jnp.arange(4))[0]

    out = run(jnp.float32(1.0))
    jax.block_until_ready(out)
    jax.effects_barrier()
    log.close()
    assert float(out) == 16.0
    assert read_metrics(tmp_path) == [{"step": t, "x": 2.0 ** (t + 1), "half": 2.0**t} for t in range(4)]


def test_plot_writes_png(tmp_path):
    rows = [{"step": s, "loss": 1.0 / (s + 1), **({"ret": float(s)} if s % 2 else {})} for s in range(20)]
    rows[5]["loss"] = float("nan")
    out = plot_metrics(rows, ["loss", "ret"], tmp_path / "plots" / "m.png", title="run")
    assert out == tmp_path / "plots" / "m.png"
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 2000
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[0] > img.shape[1] * 0.5  # two stacked subplots: taller than a single strip
    assert float(np.std(img[..., :3])) > 0.0  # something was drawn

    with MetricsLogger(tmp_path / "run", tensorboard=False, csv=False) as log:
        for r in rows:
            log.log(r["step"], {k: v for k, v in r.items() if k != "step"})
    out2 = plot_metrics(tmp_path / "run", "ret", tmp_path / "r.png")
    assert out2.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"'nope'.*available keys: loss, ret"):
        plot_metrics(rows, ["nope"], tmp_path / "x.png")


def test_progress_bar_and_format_metrics(monkeypatch):
    buf = io.StringIO()
    bar = progress(100, desc="train", unit="step", disable=False, file=buf, mininterval=0)
    bar.update(40)
    bar.set_postfix_str(format_metrics({"loss": 0.123456, "ret": jnp.asarray(1234.5)}))
    bar.refresh()
    bar.close()
    text = buf.getvalue()
    assert "train" in text and "40/100" in text
    assert "step/s" in text and "<" in text  # rate and elapsed<remaining (ETA)
    assert "loss=0.1235 ret=1234" in text

    big = io.StringIO()
    bar = progress(2_000_000, desc="env", disable=False, file=big, mininterval=0)
    bar.update(1_500_000)
    bar.close()
    assert "1.50M/2.00M" in big.getvalue()

    monkeypatch.setenv(NO_PROGRESS_ENV, "1")
    quiet = io.StringIO()
    bar = progress(10, desc="quiet", file=quiet)
    assert bar.disable
    bar.update(5)
    bar.close()
    assert quiet.getvalue() == ""
    # An explicit disable=False overrides the environment.
    assert not progress(10, desc="loud", disable=False, file=io.StringIO()).disable

    assert format_metrics({"a": 1.0, "b": 2.5, "c": np.float32(3.0)}, keys=["c", "a", "zz"]) == "c=3 a=1"
    assert format_metrics({"x": 1 / 3}, precision=2) == "x=0.33"


def test_timer_measures_the_block():
    with Timer() as t:
        inside_1 = t.elapsed
        time.sleep(0.002)
        inside_2 = t.elapsed
    done_1 = t.elapsed
    time.sleep(0.002)
    done_2 = t.elapsed
    assert 0.0 <= inside_1 <= inside_2 <= done_1
    assert done_1 == done_2  # frozen once the block is left
    # The measured span lies inside a span measured around the whole block.
    t2 = Timer()
    assert t2.elapsed == 0.0
    outer = time.perf_counter()
    with t2:
        sum(range(1000))
    assert t2.elapsed <= time.perf_counter() - outer


def test_progress_off_a_terminal_prints_one_line_per_phase(monkeypatch):
    """Output that is not a terminal (a log file, ``make demo > log``) gets no bar but lines (issue #33.7):
    the compiling phase when the loop starts, the count after the first chunk (compilation is over), later counts
    with their chunk's metrics, and the end; a count is not repeated more often than PHASE_LINE_INTERVAL_S. Driven by the
    real run driver (:func:`jaxprior.core.driver.drive`); ~0.1 s."""
    from jaxprior.core import reporting
    from jaxprior.core.driver import drive

    monkeypatch.delenv(NO_PROGRESS_ENV, raising=False)
    log = io.StringIO()  # isatty() is False, as for a file or a pipe
    bar = progress(12, desc="ppo", unit="update", file=log)
    assert isinstance(bar, reporting.PhaseLines) and bar.disable

    def advance(state, n):
        return state + n, {"loss": np.full((n,), 0.5 * state)}

    drive(0, advance=advance, done=0, total=12, chunk=4, checkpointer=None, save=lambda c, i, s: None,
          bar=bar, postfix=["loss"])
    bar.close()
    lines = log.getvalue().splitlines()
    assert lines[0].startswith("ppo: compiling, then 12 updates"), lines
    assert lines[1].startswith("ppo: 4/12 updates after ") and lines[1].endswith(" s"), lines  # compiled
    assert lines[2].startswith("ppo: done, 12/12 updates in ") and lines[2].endswith("(loss=4)"), lines
    assert len(lines) == 3  # the chunk at 8 came within PHASE_LINE_INTERVAL_S of the first: not printed

    monkeypatch.setattr(reporting, "PHASE_LINE_INTERVAL_S", 0.0)
    every = io.StringIO()
    bar = progress(4, desc="DART Pong", unit="epoch", file=every, initial=1)
    bar.update(1)
    bar.set_postfix_str("tok=1")
    bar.update(1)
    bar.set_postfix_str("tok=2")
    bar.close()
    assert every.getvalue().splitlines()[1].startswith("DART Pong: 2/4 epochs after ")
    assert every.getvalue().splitlines()[2].startswith("DART Pong: 3/4 epochs after ")
    assert every.getvalue().splitlines()[2].endswith("(tok=2)") and len(every.getvalue().splitlines()) == 4
    assert "from 1" in every.getvalue().splitlines()[0]
    # a terminal still gets tqdm's bar; --no-progress (disable=True) and JAXPRIOR_NO_PROGRESS print nothing
    tty = io.StringIO()
    tty.isatty = lambda: True
    assert not isinstance(progress(3, desc="x", file=tty), reporting.PhaseLines)
    quiet = io.StringIO()
    progress(3, desc="x", file=quiet, disable=True).close()
    monkeypatch.setenv(NO_PROGRESS_ENV, "1")
    progress(3, desc="x", file=quiet).close()
    assert quiet.getvalue() == ""


def test_tensorboard_scalars_against_env_steps(tmp_path):
    """Issue #33.6: a run logged with ``tb_step_key="env_steps"`` (every PPO run of the driver) has its
    TensorBoard scalars at the env steps, as its plots; a resume purges from the kept row's env steps on."""
    with MetricsLogger(tmp_path, tb_step_key="env_steps") as log:
        for step in (1, 2, 3):
            log.log(step, {"loss": 1.0 / 2 ** step, "env_steps": 512.0 * step})
    assert _tb_scalars(tmp_path / "tb")["loss"] == [(512, 0.5), (1024, 0.25), (1536, 0.125)]
    with MetricsLogger(tmp_path, resume_step=2, tb_step_key="env_steps") as log:
        log.log(3, {"loss": 0.75, "env_steps": 1536.0})
    events = _tb_events(tmp_path / "tb")
    starts = [ev.step for ev in events if ev.HasField("session_log") and ev.session_log.status == event_pb2.SessionLog.START]
    assert starts == [1025]
    assert (1536, 0.75) in _tb_scalars(tmp_path / "tb")["loss"]
