"""The import graph of the package follows its layers (read from the source with ``ast``).

Layers, lowest first (a module may import its own layer and the ones below, never above):

    bottom helpers (errors, registry, osutil, visualize, config, checkpoint_io)
    -> data -> models / losses / metrics / classical -> engine -> analysis -> commands -> cli

and, across the whole package: ``argparse`` only in cli.py and commands/; no import inside a
function except optional heavy dependencies (and in cli.py, which resolves the handlers).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

import semstereo

PACKAGE = Path(semstereo.__file__).parent

# first part of the module name below ``semstereo`` -> layer
LAYERS = {
    "__init__": 0,
    "errors": 0,
    "registry": 0,
    "osutil": 0,
    "visualize": 0,
    "config": 0,
    "config_classical": 0,  # the baselines: section of the schema
    "typed_config": 0,  # the config's strict loader (on main since the config engine change)
    "checkpoint_io": 0,
    "data": 1,
    "models": 2,
    "losses": 2,
    "metrics": 2,
    "classical": 2,
    "engine": 3,
    "analysis": 4,
    "commands": 5,
    "cli": 6,
    "__main__": 6,
}
ARGPARSE_ALLOWED = ("cli.py", "commands/")
# imported inside functions so that the package works (and imports fast) without them;
# albumentations costs about 0.5 s to import and only training augmentation needs it
LAZY_ALLOWED = (
    "matplotlib",
    "tensorboard",
    "torch.utils.tensorboard",
    "onnx",
    "onnxruntime",
    "submitit",
    "albumentations",
)
LAZY_ALLOWED_FILES = ("cli.py",)


@dataclass(frozen=True)
class Import:
    file: str  # relative to semstereo/, e.g. "engine/evaluation.py"
    line: int
    module: str  # absolute dotted name of what is imported
    in_function: bool

    def __str__(self) -> str:
        where = " (inside a function)" if self.in_function else ""
        return f"semstereo/{self.file}:{self.line} imports {self.module}{where}"


def module_name(rel: Path) -> str:
    parts = list(rel.with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(["semstereo", *parts])


def imports_of(source: str, rel: Path, known: set[str]) -> list[Import]:
    """Every import statement of a module, relative ones resolved; ``from X import n`` names
    the module ``X.n`` when that is a module of the package (``from semstereo import cli``)."""
    name = module_name(rel)
    package = name if rel.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(source)
    found: list[Import] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    found.append(Import(str(rel), child.lineno, alias.name, in_function))
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    anchor = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join([*anchor, *([base] if base else [])])
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    target = sub if sub in known else base
                    found.append(Import(str(rel), child.lineno, target, in_function))
            visit(child, inside)

    visit(tree, False)
    return found


def layer_of(module: str) -> int | None:
    """The layer of a ``semstereo`` module; None for other packages."""
    parts = module.split(".")
    if parts[0] != "semstereo":
        return None
    key = parts[1] if len(parts) > 1 else "__init__"
    if key not in LAYERS:
        raise AssertionError(f"{module} belongs to no layer: add semstereo.{key} to LAYERS")
    return LAYERS[key]


def _files() -> list[Path]:
    return sorted(p.relative_to(PACKAGE) for p in PACKAGE.rglob("*.py"))


@pytest.fixture(scope="module")
def all_imports() -> list[Import]:
    files = _files()
    known = {module_name(f) for f in files}
    out: list[Import] = []
    for rel in files:
        out.extend(imports_of((PACKAGE / rel).read_text(encoding="utf-8"), rel, known))
    return out


def upward(imp: Import) -> bool:
    target = layer_of(imp.module)
    return target is not None and target > layer_of(module_name(Path(imp.file)))


def argparse_outside_commands(imp: Import) -> bool:
    return imp.module.split(".")[0] == "argparse" and not imp.file.startswith(ARGPARSE_ALLOWED)


def needless_lazy(imp: Import) -> bool:
    if not imp.in_function or imp.file in LAZY_ALLOWED_FILES:
        return False
    return not any(imp.module == m or imp.module.startswith(m + ".") for m in LAZY_ALLOWED)


RULES = {"layers": upward, "argparse": argparse_outside_commands, "function-level": needless_lazy}


def offences(imports: list[Import], rule: str) -> list[Import]:
    """The imports that break ``rule``, one per statement and module."""
    bad = [i for i in imports if RULES[rule](i)]
    return list(dict.fromkeys(bad))


def test_the_walk_sees_the_package(all_imports):
    # the rules below must not pass because nothing was looked at
    assert len(_files()) > 80
    internal = [i for i in all_imports if i.module.startswith("semstereo")]
    assert len(all_imports) > 500 and len(internal) > 250
    assert any(i.in_function for i in all_imports)  # lazy matplotlib imports exist
    every_layer = {layer_of(module_name(f)) for f in _files()}
    assert every_layer == set(LAYERS.values())


@pytest.mark.parametrize("rule", sorted(RULES))
def test_import_rule(all_imports, rule):
    bad = offences(all_imports, rule)
    assert not bad, f"{len(bad)} imports break the '{rule}' rule:\n" + "\n".join(map(str, bad))


def test_the_checker_catches_each_kind_of_offence():
    known = {"semstereo.engine", "semstereo.engine.run", "semstereo.commands"}
    source = (
        "import argparse\n"
        "from ..engine import run\n"  # relative, upward: models -> engine
        "from semstereo import commands\n"  # a module named through its package
        "def f():\n"
        "    import numpy\n"  # needless function-level import
        "    import matplotlib.pyplot\n"  # allowed: optional and heavy
    )
    found = imports_of(source, Path("models/x.py"), known)
    assert [i.module for i in found] == [
        "argparse",
        "semstereo.engine.run",
        "semstereo.commands",
        "numpy",
        "matplotlib.pyplot",
    ]
    assert [i.module for i in found if upward(i)] == ["semstereo.engine.run", "semstereo.commands"]
    assert [i.module for i in found if argparse_outside_commands(i)] == ["argparse"]
    assert [i.module for i in found if needless_lazy(i)] == ["numpy"]
    # the same source is fine in a command module, except the needless lazy import
    in_commands = imports_of(source, Path("commands/x.py"), known)
    assert not any(upward(i) or argparse_outside_commands(i) for i in in_commands)
