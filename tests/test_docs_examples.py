"""The runnable examples of docs/ARCHITECTURE.md ("add an environment", "add a hook") run as printed."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_architecture_examples_run(capsys):
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    runnable = [b for b in blocks if "jaxprior/myprior" not in b]  # the chapter example is a sketch
    assert len(runnable) == 2, "expected the env and the hook examples"
    namespace: dict = {}
    exec(compile("\n".join(runnable), "docs/ARCHITECTURE.md", "exec"), namespace)
    assert [h.name for h in namespace["ppo"].hooks] == ["near_zero"]
    metrics = namespace["metrics"]
    assert metrics["near_zero/updates"].tolist() == [1, 2]  # the hook's update ran once per PPO iteration
    assert (metrics["near_zero/reward"] < 0).all()  # its reward term ran inside the rollout
    printed = capsys.readouterr().out.strip().splitlines()
    assert float(printed[0]) <= 0.0  # the env example's evaluation return (rewards are -|x|)
