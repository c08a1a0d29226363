"""The layer rules of docs/ARCHITECTURE.md, read from every module's imports with ``ast``.

core <- envs <- chapters (the packages of ``experiments.CHAPTERS``) <- experiments <- cli (jaxprior/cli.py,
jaxprior/demo.py, jaxprior/metrics_cli.py). ``eval`` is a leaf that imports nothing of jaxprior outside itself; chapters may use it.
Function-local imports count as much as module-level ones, and so does ``importlib.import_module("a.b")`` (or
``__import__``) of a literal string. ``benchmarks/`` and ``scripts/`` are tools: they may import any layer, but no
private name. No module uses another module's private name, imported (``from a import _x``) or reached through an
attribute (``a._x``, ``a.b._x``). A failure names the file, the line and the import.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

import experiments

ROOT = pathlib.Path(__file__).resolve().parents[1]
CHAPTERS = tuple(chapter.package for chapter in experiments.CHAPTERS.values())
TOOLS = ("benchmarks", "scripts")

#: layer -> layers it may import (itself included where listed)
ALLOWED = {
    "root": {"core"},
    "core": {"core"},
    "envs": {"core", "envs"},
    "eval": {"eval"},
    **{c: {"core", "envs", "eval", c} for c in CHAPTERS},
    "experiments": {"core", "envs", "eval", "experiments", *CHAPTERS},
    "cli": {"root", "core", "envs", "eval", "experiments", "cli", *CHAPTERS},
    "tools": {"root", "core", "envs", "eval", "experiments", "cli", "tools", *CHAPTERS},
}


def layer_of(module: str) -> str | None:
    """The layer of a dotted module name, or None for a module outside jaxprior, experiments and the tools."""
    parts = module.split(".")
    if parts[0] == "experiments":
        return "experiments"
    if parts[0] in TOOLS:
        return "tools"
    if parts[0] != "jaxprior":
        return None
    if len(parts) == 1:
        return "root"
    if parts[1] in ("cli", "demo", "metrics_cli"):
        return "cli"
    return parts[1]


def _is_module(dotted: str) -> bool:
    path = ROOT.joinpath(*dotted.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def _literal_import(node: ast.Call) -> str | None:
    """``importlib.import_module("a.b")`` / ``import_module("a.b")`` / ``__import__("a.b")`` -> ``"a.b"``."""
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else None
    if name in ("import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant) \
            and isinstance(node.args[0].value, str):
        return node.args[0].value
    return None


def _module_of(path: pathlib.Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def imports_of(path: pathlib.Path) -> list[tuple[int, str]]:
    """Every ``import x`` / ``from x import y`` / literal ``import_module("x")`` in the file (any depth), as
    (line, module)."""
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
        elif isinstance(node, ast.Call) and (target := _literal_import(node)):
            found.append((node.lineno, target))
    return found


def module_files():
    for top in ("jaxprior", "experiments", *TOOLS):
        if (ROOT / top).is_dir():
            yield from sorted((ROOT / top).rglob("*.py"))


def layer_violations() -> list[str]:
    out = []
    for path in module_files():
        mine = layer_of(_module_of(path))
        for line, target in imports_of(path):
            theirs = layer_of(target)
            if theirs is not None and theirs not in ALLOWED[mine]:
                out.append(f"{path.relative_to(ROOT)}:{line}: {mine} imports {target} ({theirs}); "
                           f"{mine} may import only {sorted(ALLOWED[mine])}")
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _module_names(tree: ast.AST) -> dict[str, str]:
    """Local names bound to a project module by an import anywhere in the file: ``import a.b as m`` -> m,
    ``from a import b`` (b a module) -> b, ``import a.b`` -> a."""
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if layer_of(a.name) is not None:
                    if a.asname:
                        names[a.asname] = a.name
                    else:
                        names[a.name.split(".")[0]] = a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level and layer_of(node.module):
            for a in node.names:
                if _is_module(f"{node.module}.{a.name}"):
                    names[a.asname or a.name] = f"{node.module}.{a.name}"
    return names


def _dotted(node: ast.AST, names: dict[str, str]) -> str | None:
    """The module an expression such as ``m`` or ``jaxprior.core.config`` names, or None."""
    if isinstance(node, ast.Name):
        return names.get(node.id)
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value, names)
        if base is not None and _is_module(f"{base}.{node.attr}"):
            return f"{base}.{node.attr}"
    return None


def private_imports() -> list[str]:
    """Another module's private name: ``from jaxprior.x import _name``, or ``x._name`` / ``jaxprior.x._name``
    through a module bound by an import."""
    out = []
    for path in module_files():
        tree = ast.parse(path.read_text())
        mine = _module_of(path)
        names = _module_names(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and layer_of(node.module):
                for a in node.names:
                    if _private(a.name):
                        out.append(f"{path.relative_to(ROOT)}:{node.lineno}: imports the private {node.module}.{a.name}")
            elif isinstance(node, ast.Attribute) and _private(node.attr):
                module = _dotted(node.value, names)
                if module is not None and module != mine:
                    out.append(f"{path.relative_to(ROOT)}:{node.lineno}: uses the private {module}.{node.attr}")
    return list(dict.fromkeys(out))  # one line per breach, even where a line uses the name twice


def test_every_import_follows_the_layer_rules():
    bad = layer_violations()
    assert not bad, "layer rule broken:\n" + "\n".join(bad)


def test_no_module_uses_another_modules_private_names():
    bad = private_imports()
    assert not bad, "\n".join(bad)


@pytest.fixture
def fake_root(tmp_path, monkeypatch):
    """An empty project tree (jaxprior/core, jaxprior/dart/experiment.py, experiments/) the checkers read instead."""
    (tmp_path / "jaxprior" / "core").mkdir(parents=True)
    (tmp_path / "jaxprior" / "dart").mkdir()
    (tmp_path / "jaxprior" / "dart" / "experiment.py").write_text("def _checkpoint_dir(p):\n    return p\n")
    for package in ("jaxprior", "jaxprior/core", "jaxprior/dart"):
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "experiments").mkdir()
    monkeypatch.setattr(__import__(__name__), "ROOT", tmp_path)
    return tmp_path


@pytest.mark.parametrize("source, line, expected", [
    ("from jaxprior.stride import policy\n", 1, "core imports jaxprior.stride (stride)"),
    ("def f():\n    import experiments.dart\n", 2, "core imports experiments.dart (experiments)"),
    ("import importlib\nmod = importlib.import_module('jaxprior.stride.policy')\n", 2,
     "core imports jaxprior.stride.policy (stride)"),
    ("m = __import__('jaxprior.cli')\n", 1, "core imports jaxprior.cli (cli)"),
])
def test_the_checker_names_the_offending_line(fake_root, source, line, expected):
    """The checker itself fails on a core module that imports upwards, naming file and line."""
    (fake_root / "jaxprior" / "core" / "bad.py").write_text(source)
    bad = layer_violations()
    assert bad == [f"jaxprior/core/bad.py:{line}: {expected}; core may import only ['core']"]


@pytest.mark.parametrize("where, source, expected", [
    ("jaxprior/core/bad.py", "from jaxprior.dart.experiment import _checkpoint_dir\n",
     "1: imports the private jaxprior.dart.experiment._checkpoint_dir"),
    ("jaxprior/core/bad.py", "from jaxprior.dart import experiment\n\nexperiment._checkpoint_dir('r')\n",
     "3: uses the private jaxprior.dart.experiment._checkpoint_dir"),
    ("jaxprior/core/bad.py", "def f():\n    import jaxprior.dart.experiment as E\n    return E._checkpoint_dir\n",
     "3: uses the private jaxprior.dart.experiment._checkpoint_dir"),
    ("jaxprior/core/bad.py", "import jaxprior.dart.experiment\njaxprior.dart.experiment._checkpoint_dir('r')\n",
     "2: uses the private jaxprior.dart.experiment._checkpoint_dir"),
    ("benchmarks/bad.py", "from jaxprior.dart import experiment\nexperiment._checkpoint_dir('r')\n",
     "2: uses the private jaxprior.dart.experiment._checkpoint_dir"),
    ("scripts/dart/bad.py", "from jaxprior.dart.experiment import _checkpoint_dir\n",
     "1: imports the private jaxprior.dart.experiment._checkpoint_dir"),
])
def test_the_private_name_checker_fails_on_each_form(fake_root, where, source, expected):
    """Each way of reaching another module's private name is named, in the library and in the tools."""
    path = fake_root / where
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(source)
    assert private_imports() == [f"{where}:{expected}"]


def test_tools_may_import_every_layer_but_are_checked(fake_root):
    """benchmarks/ and scripts/ import the cli and the chapters without a layer breach, and are read at all."""
    (fake_root / "benchmarks").mkdir()
    (fake_root / "benchmarks" / "ok.py").write_text("import jaxprior.cli\nfrom jaxprior.dart import experiment\n")
    assert layer_violations() == [] and private_imports() == []
    assert fake_root / "benchmarks" / "ok.py" in list(module_files())
