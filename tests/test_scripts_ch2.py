"""Smoke tests of the chapter-2 scripts in ``scripts/ch2/`` on committed records (no training, no compile; run in-process)."""

import json
import pathlib

from scripts.ch2 import config_diff

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _diff(capsys, *argv):
    rc = config_diff.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_config_diff_names_the_keys_a_record_and_a_preset_differ_in(tmp_path, capsys):
    # the 12 Hz medium Table 2.6 predates goal_bonus_priors; each process ran two of the four settings
    rec = RESULTS / "ch2_medium_12hz_20261218_summary_task_dynamic.json"
    rc, _, err = _diff(capsys, "--preset", "medium", "--absent-as-default", rec, "--json", tmp_path / "d.json")
    assert rc == 1, err
    rows = json.loads((tmp_path / "d.json").read_text())[str(rec)]
    from jaxprior.envs import cphysics

    here = cphysics.resolve("auto")  # the engine today's preset runs on here; the record ran on MJX
    assert {r[0] for r in rows} == {"config.goal_bonus_priors", "config.settings"} | (
        {"config.physics"} if here != "mjx" else set())
    assert ["config.goal_bonus_priors", "false (absent: default)", True] in rows
    # the run's own config.json against the preset that made it: nothing differs; a record without a
    # config is named as such, and a file that is not a record is refused in one line (exit 2)
    config = json.loads(rec.read_text())["config"]
    import experiments
    from jaxprior.core.config import to_dict

    today = {**to_dict(experiments.presets("reward")["medium"]()), "physics": here}  # as a run records it
    (tmp_path / "config.json").write_text(json.dumps(today))
    rc, out, err = _diff(capsys, "--preset", "medium", tmp_path / "config.json")
    assert rc == 0 and "0 key(s) differ" in out, out + err
    assert config["prior_epochs"] == today["prior_epochs"]  # the record is read, not the preset twice
    rc, out, _ = _diff(capsys, "--preset", "medium", RESULTS / "ch2_medium_summary.json")
    assert rc == 1 and "records no config" in out
    (tmp_path / "bad.json").write_text("{not json")
    rc, _, err = _diff(capsys, "--preset", "medium", tmp_path / "bad.json")
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "bad.json" in err
