"""``jaxprior demo``'s directory rule and its resume (issue #33 point 1), through the real command line.

The demo starts only in a new or empty ``--out``; a directory holding anything is refused with one line and
exit 2 and left byte-identical (the runs of ``make train-*`` in ``runs/`` included, ``--force`` or not), unless
it is a demo's own (its ``demo.json``): then ``--resume`` continues it and ``--force`` replaces it. A Ctrl-C
names the command that continues, and that command keeps the finished sections.

The sections are replaced by two of the demo's real, cheap ones (the transformer KV cache, ~2 s to compile) and
stand-ins that count their calls or raise ``KeyboardInterrupt``: what is tested is the demo's bookkeeping, which
is the same whatever a section computes; the chapter sections' own resume is tested with each chapter.
"""

from __future__ import annotations

import hashlib
import json
import pathlib

import pytest

from jaxprior import demo
from jaxprior.cli import main


def snapshot(root: pathlib.Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))}


@pytest.fixture
def sections(monkeypatch):
    """The demo's sections replaced: ``core`` is the real KV-cache section, the others count their calls, and
    ``calls["interrupt"]`` names a section that raises KeyboardInterrupt (once)."""
    calls = {"interrupt": None}

    def make(name):
        def section(out: pathlib.Path, show_progress: bool):
            calls[name] = calls.get(name, 0) + 1
            if calls["interrupt"] == name:
                calls["interrupt"] = None
                raise KeyboardInterrupt
            (out / name).mkdir(exist_ok=True)
            (out / name / "result.txt").write_text(f"{name} ran\n")
            return f"## {name}\n", {name: {"calls": calls[name]}}

        return section

    def core(out, show_progress):
        calls["core"] = calls.get("core", 0) + 1
        return demo._transformer_section()

    monkeypatch.setattr(demo, "SECTIONS", {"core": core, "reward": make("reward"), "dart": make("dart"),
                                           "stride": make("stride")})
    return calls


def _refused(argv, root, capsys, words, status=2) -> str:
    before = snapshot(root)
    capsys.readouterr()
    assert main([str(a) for a in argv]) == status
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxprior demo: ") and "Traceback" not in err, err
    for w in words:
        assert str(w) in lines[0], (w, lines[0])
    assert snapshot(root) == before
    return lines[0]


def test_demo_never_replaces_a_directory_it_did_not_write(tmp_path, capsys, sections):
    """``--out runs`` holding the runs of ``make train-*`` (named as the demo's sub-directories) is refused, with
    and without ``--force``, and with ``--resume``; nothing is run or deleted. Fails on a demo that empties its
    sub-directories before it starts (#33.1)."""
    runs = tmp_path / "runs"
    for name in ("ppo", "reward", "dart", "stride"):
        (runs / name / "checkpoints").mkdir(parents=True)
        (runs / name / "metrics.csv").write_text("step,x\n1,2\n")
    for extra in ([], ["--force"], ["--resume"]):
        line = _refused(["demo", "--out", runs, *extra], tmp_path, capsys, [runs, "new or empty"])
        assert "--force" not in line.replace("--force replaces", "")  # no advice that cannot work here
    assert sections.get("core") is None and sections.get("reward") is None


def test_demo_resume_force_and_their_refusals(tmp_path, capsys, sections):
    out = tmp_path / "demo"
    _refused(["demo", "--out", out, "--resume"], tmp_path, capsys, ["nothing to resume", out])
    _refused(["demo", "--out", out, "--resume", "--force"], tmp_path, capsys, ["--resume", "--force"])
    # interrupted in the third section: one line naming the command that continues, exit 130
    sections["interrupt"] = "dart"
    capsys.readouterr()
    assert main(["demo", "--out", str(out), "--no-progress"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"jaxprior demo --out {out} --resume" in err[0] and "section dart" in err[0], err
    assert "core, reward are kept" in err[0], err
    manifest = json.loads((out / demo.MANIFEST).read_text())
    assert sorted(manifest["sections"]) == ["core", "reward"]
    # a second plain start is refused (one line, nothing touched) and points to --resume and --force
    _refused(["demo", "--out", out], tmp_path, capsys, ["--resume", "--force", "already holds a demo"])
    # the advised command continues: finished sections are kept, not run again
    assert main(["demo", "--out", str(out), "--no-progress", "--resume"]) == 0
    assert sections["core"] == 1 and sections["reward"] == 1 and sections["dart"] == 2 and sections["stride"] == 1
    report = (out / "report.md").read_text()
    assert "## 3. Transformer KV cache" in report and "## reward" in report and "## stride" in report
    figures = json.loads((out / "figures.json").read_text())
    assert figures["dart"] == {"calls": 2} and figures["transformer"]["kv_cache_max_abs_error"] < 1e-4
    # --force replaces it (everything runs again), but not when the directory also holds a file of the user's
    (out / "notes.txt").write_text("mine\n")
    _refused(["demo", "--out", out, "--force"], tmp_path, capsys, ["notes.txt", "--force"])
    (out / "notes.txt").unlink()
    assert main(["demo", "--out", str(out), "--no-progress", "--force"]) == 0
    assert sections["core"] == 2 and sections["reward"] == 2 and sections["dart"] == 3
    assert sorted(json.loads((out / demo.MANIFEST).read_text())["sections"]) == ["core", "dart", "reward", "stride"]


def test_section_continues_only_a_run_with_a_checkpoint(tmp_path):
    """A section's run directory with a checkpoint is resumed; one interrupted before its first checkpoint is
    emptied, so that the section starts its run over instead of being refused as a started run."""
    started = tmp_path / "dart"
    (started / "checkpoints" / "2" / "index").mkdir(parents=True)
    assert demo._continue(started) is True and (started / "checkpoints" / "2").is_dir()
    early = tmp_path / "stride"
    early.mkdir()
    (early / "metrics.jsonl").write_text('{"step": 1}\n')
    assert demo._continue(early) is False and not early.exists()
