"""The runnable examples of docs/ARCHITECTURE.md ("How to add an env, a hook, a prior, a chapter") run as printed,
in order, and do what the text says they do. About 30 s on 2 cores (three small PPO programs compile)."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_architecture_examples_run(capsys, tmp_path):
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 4, "expected the env, hook, prior and chapter examples"
    namespace: dict = {}
    exec(compile("\n".join(blocks), "docs/ARCHITECTURE.md", "exec"), namespace)
    printed = capsys.readouterr().out.strip().splitlines()
    assert float(printed[0]) <= 0.0  # the env example's evaluation return (rewards are -|x|)

    # the hook: its update ran once per PPO iteration, its reward term inside the rollout
    assert [h.name for h in namespace["ppo"].hooks] == ["near_zero"]
    metrics = namespace["metrics"]
    assert metrics["near_zero/updates"].tolist() == [1, 2] and (metrics["near_zero/reward"] < 0).all()
    assert (namespace["prior_metrics"]["expert_prior/reward"] <= 0).all()

    # the prior: fitted on the expert observations, maximal (0) at their mean
    prior = namespace["prior"]
    assert abs(float(prior.mean[0])) < 0.01 and 0.04 < float(prior.std[0]) < 0.06

    # the chapter: presets listed, a run trained, a second run in the same directory refused, --help-config
    assert printed[-1].startswith("tiny") and "smoke run" in printed[-1]
    main, presets = namespace["main"], namespace["PRESETS"]
    run_dir = str(tmp_path / "run")
    assert main(["train", "--run-dir", run_dir], presets) == 0
    assert "myprior: 2 updates" in capsys.readouterr().out
    assert (tmp_path / "run" / "metrics.jsonl").exists()
    assert main(["train", "--run-dir", run_dir], presets) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["train", "--help-config"], presets) == 0 and "weight" in capsys.readouterr().out

