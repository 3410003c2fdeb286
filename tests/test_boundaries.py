"""The package boundaries: the benchmark (envs/) never imports the learner (tempo_sb3/), and the library imports
nothing of the benchmark, so a user's own env and tasks plug into TEMPO as CALVIN's replica does."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_packages(path: Path) -> set[str]:
    """The top-level package of every import statement in a file (at any depth: function-level imports count)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package, forbidden", [("envs", "tempo_sb3"), ("tempo_sb3", "envs"),
                                                ("tempo_sb3", "analysis"), ("envs", "analysis")])
def test_no_file_of_a_package_imports_the_other(package, forbidden):
    offenders = [str(p.relative_to(ROOT)) for p in sorted((ROOT / package).rglob("*.py"))
                 if forbidden in imported_packages(p)]
    assert offenders == [], f"{package}/ must not import {forbidden}: {offenders}"


def test_the_scan_sees_function_level_imports(tmp_path):
    source = tmp_path / "m.py"
    source.write_text("def f():\n    from tempo_sb3.policies import load_model\n    import envs.chains\n")
    assert imported_packages(source) == {"tempo_sb3", "envs"}
