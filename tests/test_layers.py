"""The package's layers: no module imports a module of a higher layer. Read from every import
statement of every module (those inside functions included) with ``ast``; nothing is imported.

Layers, low to high (a module may import its own layer and those below it), as
docs/architecture.md has them: the basics (errors, parameters and their options, files,
progress events), planning, physics, pipeline, reporting, sweep, the commands (bench, display,
commands), then the command line (cli, __main__). Scripts stand outside the package and may
import any of it."""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
PACKAGE = "wiregrasp_batch"

LAYERS = (
    ("", "errors", "params", "options", "files", "progress", "versions", "children", "lazy",
     "scenes"),
    ("planning",),
    ("physics",),
    ("pipeline",),
    ("reporting",),
    ("sweep",),
    ("bench", "display", "commands"),
    ("cli", "__main__"),
)
"""Each layer's top-level modules and folders of the package ('' is the package itself)."""

LAYER = {name: k for k, names in enumerate(LAYERS) for name in names}


def layer_of(module: str) -> int:
    """The layer of ``wiregrasp_batch.<top>[...]`` (KeyError: a module no layer names)."""
    parts = module.split(".")
    return LAYER[parts[1] if len(parts) > 1 else ""]


def module_name(path: str) -> str:
    """The dotted name of the module at ``path`` (a file of the package)."""
    rel = os.path.relpath(path, ROOT)[:-len(".py")].split(os.sep)
    return ".".join(rel[:-1] if rel[-1] == "__init__" else rel)


def _is_module(name: str) -> bool:
    base = os.path.join(ROOT, *name.split("."))
    return os.path.isfile(base + ".py") or os.path.isfile(os.path.join(base, "__init__.py"))


def imported(source: str, module: str, is_package: bool = False) -> list:
    """(line, module) of every package module that ``source`` (module ``module``) imports:
    ``from wiregrasp_batch.x import name`` imports ``wiregrasp_batch.x``, or the module
    ``wiregrasp_batch.x.name`` where that is one."""
    here = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from the module's own package upward
                up = here.split(".")[:len(here.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.append((node.lineno, sub if _is_module(sub) else base))
    return sorted({(n, m) for n, m in found if m == PACKAGE or m.startswith(PACKAGE + ".")})


def upward_imports(path: str, source: str) -> list:
    """'path:line: a imports b (layer i > j)' for each import of a higher layer."""
    module = module_name(path)
    own = layer_of(module)
    bad = []
    for line, target in imported(source, module, path.endswith("__init__.py")):
        if layer_of(target) > own:
            bad.append(f"{os.path.relpath(path, ROOT)}:{line}: {module} imports {target} "
                       f"(layer {layer_of(target)} above its {own})")
    return bad


def package_files() -> list:
    out = []
    for folder, dirs, files in os.walk(os.path.join(ROOT, PACKAGE)):
        dirs[:] = [d for d in dirs if d != "__pycache__"]
        out += [os.path.join(folder, f) for f in sorted(files) if f.endswith(".py")]
    return out


def test_no_module_imports_a_higher_layer():
    bad = []
    for path in package_files():
        with open(path) as f:
            bad += upward_imports(path, f.read())
    assert not bad, "\n".join(bad)


def test_every_module_has_a_layer():
    """A new top-level module or folder must be given its place in ``LAYERS``, and every
    place there is a module or folder of the package (none that was removed)."""
    unplaced = []
    for path in package_files():
        try:
            layer_of(module_name(path))
        except KeyError:
            unplaced.append(module_name(path))
    assert not unplaced
    installed_from_root = {"scenes"}  # pyproject.toml's package-dir: the top-level scenes/
    assert not [name for name in LAYER if name and not _is_module(f"{PACKAGE}.{name}")
                and not (name in installed_from_root and _is_module(name))]


def test_the_layers_are_those_of_architecture_md():
    """docs/architecture.md's numbered list of layers names each layer's modules and folders,
    in this order."""
    import re

    with open(os.path.join(ROOT, "docs", "architecture.md")) as f:
        text = f.read()
    section = text[text.index("## Layers"):text.index("## Data flow")]
    items = re.findall(r"^\d+\. (.+?)(?=^\d+\. |\Z)", section, re.M | re.S)
    documented = [set(re.findall(r"`([a-z_]+)(?:/|\.py)?`", item)) for item in items]
    assert len(documented) == len(LAYERS)
    for k, (names, doc) in enumerate(zip(LAYERS, documented, strict=True)):
        assert set(names) - {""} <= doc, (k + 1, set(names) - doc)


def test_every_module_has_its_tests_in_the_map():
    """tests/README.md's map names every module of the package once, with test files that
    exist, and every test file of tests/ is in it (a new module or test file gets its place)."""
    import re

    with open(os.path.join(ROOT, "tests", "README.md")) as f:
        rows = re.findall(r"^\| `([^`]+)` \| (.+) \|$", f.read(), re.M)
    mapped = [name for name, _ in rows]
    modules = sorted(os.path.relpath(p, os.path.join(ROOT, PACKAGE)) for p in package_files()
                     if not (p.endswith("__init__.py") and os.path.dirname(p) != os.path.join(
                         ROOT, PACKAGE)))
    assert sorted(mapped) == modules
    named = {t for _, tests in rows for t in re.findall(r"test_[a-z_]+\.py", tests)}
    files = {f for f in os.listdir(os.path.join(ROOT, "tests")) if re.fullmatch(r"test_.+\.py", f)}
    assert named <= files, named - files
    assert files - named <= {"test_layers.py", "test_scripts.py"}


@pytest.mark.parametrize("source, bad", [
    ("from wiregrasp_batch.sweep.store import Store", True),
    ("import wiregrasp_batch.cli", True),
    ("def f():\n    from wiregrasp_batch import sweep\n", True),
    ("from ..sweep import store", True),
    ("from wiregrasp_batch.physics.verdicts import Verdict", False),
    ("from wiregrasp_batch.commands import cmd_run", True),
    ("from wiregrasp_batch.reporting import text", False),
    ("from wiregrasp_batch import files", False),
    ("import numpy", False),
])
def test_the_check_sees_an_import_of_a_higher_layer(source, bad):
    """Every spelling of an import is read: a reporting module importing the sweep, the
    command line, from inside a function, relatively; its own layer and lower ones pass."""
    path = os.path.join(ROOT, PACKAGE, "reporting", "results.py")
    assert bool(upward_imports(path, source)) == bad
