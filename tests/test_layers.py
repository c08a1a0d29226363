"""The layer rules of docs/ARCHITECTURE.md, read from every module's imports with ``ast``.

core <- envs <- chapters (reward, dart, stride, brax_ppo) <- experiments <- cli (jaxprior/cli.py, jaxprior/demo.py,
jaxprior/metrics_cli.py).
``eval`` is a leaf that imports nothing of jaxprior outside itself; chapters may use it. Function-local imports
count as much as module-level ones. A failure names the file, the line and the import.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHAPTERS = ("reward", "dart", "stride", "brax_ppo")

#: layer -> layers it may import (itself included where listed)
ALLOWED = {
    "root": {"core"},
    "core": {"core"},
    "envs": {"core", "envs"},
    "eval": {"eval"},
    **{c: {"core", "envs", "eval", c} for c in CHAPTERS},
    "experiments": {"core", "envs", "eval", "experiments", *CHAPTERS},
    "cli": {"root", "core", "envs", "eval", "experiments", "cli", *CHAPTERS},
}


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name, or None for a module outside jaxprior and experiments."""
    parts = module.split(".")
    if parts[0] == "experiments":
        return "experiments"
    if parts[0] != "jaxprior":
        return None
    if len(parts) == 1:
        return "root"
    if parts[1] in ("cli", "demo", "metrics_cli"):
        return "cli"
    return parts[1]


def imports_of(path: pathlib.Path) -> list[tuple[int, str]]:
    """Every ``import x`` / ``from x import y`` in the file (any depth), as (line, module)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                pkg = path.relative_to(ROOT).with_suffix("").parts[:-1]
                base = ".".join(pkg[: len(pkg) - node.level + 1])
                found.append((node.lineno, f"{base}.{node.module}" if node.module else base))
            elif node.module == "jaxprior":  # `from jaxprior import core`: the module named, else the root
                found += [(node.lineno, f"jaxprior.{a.name}" if (ROOT / "jaxprior" / a.name).exists()
                           or (ROOT / "jaxprior" / f"{a.name}.py").exists() else "jaxprior") for a in node.names]
            elif node.module:
                found.append((node.lineno, node.module))
    return found


def module_files():
    for top in ("jaxprior", "experiments"):
        yield from sorted((ROOT / top).rglob("*.py"))


def layer_violations() -> list[str]:
    out = []
    for path in module_files():
        mod = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        mine = layer_of(mod)
        for line, target in imports_of(path):
            theirs = layer_of(target)
            if theirs is not None and theirs not in ALLOWED[mine]:
                out.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {target} ({theirs}); "
                           f"{mine} may import only {sorted(ALLOWED[mine])}")
    return out


def private_imports() -> list[str]:
    """``from jaxprior.x import _name`` of another module's private name."""
    out = []
    for path in module_files():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and layer_of(node.module):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        out.append(f"{path.relative_to(ROOT)}:{node.lineno}: imports the private {node.module}.{a.name}")
    return out


def test_every_import_follows_the_layer_rules():
    bad = layer_violations()
    assert not bad, "layer rule broken:\n" + "\n".join(bad)


def test_no_module_imports_another_modules_private_names():
    bad = private_imports()
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("source, expected", [
    ("from jaxprior.stride import policy\n", "core imports jaxprior.stride (stride)"),
    ("def f():\n    import experiments.dart\n", "core imports experiments.dart (experiments)"),
])
def test_the_checker_names_the_offending_line(tmp_path, monkeypatch, source, expected):
    """The checker itself fails on a core module that imports upwards, naming file and line."""
    fake = tmp_path / "jaxprior" / "core"
    fake.mkdir(parents=True)
    (fake / "bad.py").write_text(source)
    (tmp_path / "experiments").mkdir()
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    bad = layer_violations()
    line = source.count("\n", 0, source.index("import")) + 1
    assert bad == [f"jaxprior/core/bad.py:{line}: {expected}; core may import only ['core']"]
