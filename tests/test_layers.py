"""The package's layers (docs/architecture.md): imports go one way, old paths still work."""

from __future__ import annotations

import ast
import importlib
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "roboat"


def test_import_contracts_hold() -> None:
    """`lint-imports` (import-linter, contracts in pyproject.toml) finds no broken contract."""
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    if not Path(exe).exists():
        pytest.skip("import-linter is not installed (pip install '.[test]')")
    out = subprocess.run([exe], cwd=SRC.parents[1], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


def test_no_module_of_the_package_uses_a_deprecated_path() -> None:
    from roboat._moved import MOVED

    old_top = {k.split(".")[1] for k in MOVED}
    offenders = []
    for f in SRC.rglob("*.py"):
        if f.name == "_moved.py":
            continue
        pkg = f.relative_to(SRC).parent.parts
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = list(pkg[: len(pkg) - node.level + 1])
                target = base + (node.module.split(".") if node.module else [])
                if len(target) == 1 and target[0] in old_top:
                    offenders.append(f"{f.relative_to(SRC)}: from {'.' * node.level}{node.module}")
                if not node.module and not base:
                    offenders += [f"{f.relative_to(SRC)}: from . import {a.name}"
                                  for a in node.names if a.name in old_top]
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                offenders += [f"{f.relative_to(SRC)}: {n}" for n in names if n in MOVED]
    assert not offenders, offenders


@pytest.mark.parametrize("old, new, name", [
    ("roboat.lbnmpc", "roboat.control.lbnmpc", "LBNMPC"),
    ("roboat.platform", "roboat.model.platform", "Platform"),
    ("roboat.rti", "roboat.ocp.rti", "RtiSolver"),
    ("roboat.scenario", "roboat.study.scenario", "load_scenario"),
])
def test_old_module_paths_still_work_and_warn(old: str, new: str, name: str) -> None:
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(old)
    assert mod is importlib.import_module(new)  # one module object, not a copy
    assert getattr(mod, name) is getattr(importlib.import_module(new), name)
    assert any(issubclass(w.category, DeprecationWarning) and new in str(w.message) for w in caught)


def test_public_names_are_listed_and_importable() -> None:
    import roboat

    for name in roboat.__all__:
        assert getattr(roboat, name) is not None
    assert {"LBNMPC", "load_scenario", "simulate", "Platform"} <= set(dir(roboat))


def test_sim_command_alias_warns() -> None:
    import roboat.control
    import roboat.sim

    with pytest.warns(DeprecationWarning, match="roboat.control"):
        cmd = roboat.sim.Command
    assert cmd is roboat.control.Command
