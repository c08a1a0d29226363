"""benchmarks/common.py never replaces a result; benchmarks/gpu_campaign.py walks its steps (issue #31.5, #38.3).

Cost: one real campaign step at its dry-run size (``c1_physics_mjx_jax``: the excavator's ``mjx.step`` scan at
1 and 2 worlds, compiled on the CPU in a child process, ~20-40 s on 2 cores), then cheap calls.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import pytest

from benchmarks import common, gpu_campaign as gc


def test_write_result_never_replaces_a_file(tmp_path, monkeypatch):
    monkeypatch.delenv("JAXPRIOR_BENCH_FORCE", raising=False)
    first = common.write_result("probe", {"a": 1}, {"x": 1.0}, out_dir=tmp_path)
    second = common.write_result("probe", {"a": 2}, {"x": 2.0}, out_dir=tmp_path)
    assert first != second and first.exists() and second.exists()
    day = time.strftime("%Y%m%d", time.gmtime())
    assert first.name == f"probe_{common.device_tag()}_{day}.json"
    assert second.name == f"probe_{common.device_tag()}_{day}b.json"
    assert json.loads(first.read_text())["config"] == {"a": 1}  # the first record is untouched
    assert json.loads(second.read_text())["config"] == {"a": 2}
    forced = common.write_result("probe", {"a": 3}, {"x": 3.0}, out_dir=tmp_path, force=True)
    assert forced.name == f"probe_{common.device_tag()}.json"
    assert not list(tmp_path.glob("*.tmp"))


def test_run_step_kills_a_step_at_its_limit(tmp_path):
    step = gc.STEPS[0]
    t = time.monotonic()
    rc, wall, cut = gc.run_step(step, ["-c", "import time; print('started', flush=True); time.sleep(60)"], 1.0,
                                tmp_path / "log.txt", tmp_path, {"PATH": "/usr/bin:/bin"})
    assert cut and rc == 124 and wall < 30 and time.monotonic() - t < 30
    assert "started" in (tmp_path / "log.txt").read_text()


def test_bad_arguments_exit_2(capsys):
    assert gc.main(["--only", "zz"]) == 2
    assert "unknown step" in capsys.readouterr().err
    assert gc.main(["--budget", "0"]) == 2


@pytest.fixture(scope="module")
def dry_c1(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    rc = gc.main(["--dry-run", "--only", "c1", "--out", str(out), "--state", str(out / "state")])
    return rc, out


def test_dry_run_step_writes_its_record_and_is_then_skipped(dry_c1, capsys):
    rc, out = dry_c1
    assert rc == 0
    (path,) = out.glob("campaign_c1_physics_mjx_jax_*.json")
    rec = json.loads(path.read_text())
    assert rec["status"] == "ok" and rec["rc"] == 0 and rec["dry_run"] and rec["code"] == gc.code_hash()
    (bench,) = rec["records"]
    rows = bench["record"]["figures"]["excavator"]["rows"]
    assert [r["worlds"] for r in rows] == [1, 2]
    assert all(r["finite"] and r["physics_steps_per_s"] > 0 for r in rows)
    assert "physics steps/s" in rec["log"]
    mtime = path.stat().st_mtime_ns
    capsys.readouterr()
    # the second call finds the record for this card and code and runs nothing
    assert gc.main(["--dry-run", "--only", "c1", "--out", str(out), "--state", str(out / "state")]) == 0
    assert "skip: ok" in capsys.readouterr().out
    assert path.stat().st_mtime_ns == mtime
    assert gc.main(["--dry-run", "--list", "--out", str(out), "--state", str(out / "state")]) == 0
    listing = capsys.readouterr().out.splitlines()
    line = {l.split()[1]: l.split()[2] for l in listing[1:]}
    assert line["c1_physics_mjx_jax"] == "ok" and line["a2_dart_f32_sequential"] == "todo"
    assert len(line) == len(gc.STEPS)


def test_a_record_of_other_code_does_not_count(dry_c1):
    _, out = dry_c1
    step = next(s for s in gc.STEPS if s.id.startswith("c1"))
    card = gc.card_name(True)
    assert gc.find_record(step, card, gc.code_hash(), [out]) is not None
    assert gc.find_record(step, card, "000000000000", [out]) is None
    cut = {"status": "cut"}
    resumable = next(s for s in gc.STEPS if s.resumable)
    assert gc.is_done(cut, step) and not gc.is_done(cut, resumable)
