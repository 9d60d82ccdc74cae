"""The layering of ``agents/``: which wing may import which (issue 8's layout).

planners import nothing from evaluation, rl, bench or cli; rl imports the planners'
interface, the global layer and the safety shield (planner services the guided policy
consumes) only; evaluation imports planners and rl, never bench or cli; nothing imports cli.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent / "agents"
WINGS = ("planners", "rl", "evaluation", "bench")
# wing -> the agents.* modules it may import (prefixes)
ALLOWED = {
    "planners": ("agents.planners",),
    "rl": ("agents.rl", "agents.planners.policy", "agents.planners.global_layer",
           "agents.planners.safety"),
    "evaluation": ("agents.evaluation", "agents.planners", "agents.rl"),
    "bench": ("agents.bench", "agents.planners", "agents.rl", "agents.evaluation"),
}


def _agents_imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
        elif isinstance(node, ast.Import):
            names.extend(alias.name for alias in node.names)
    return [name for name in names if name == "agents" or name.startswith("agents.")]


def test_every_module_lives_in_a_wing_or_is_the_cli() -> None:
    top = sorted(p.name for p in ROOT.glob("*.py"))
    assert top == ["__init__.py", "cli.py"]
    assert sorted(p.name for p in ROOT.iterdir() if p.is_dir() and p.name != "__pycache__") \
        == sorted(WINGS)


@pytest.mark.parametrize("wing", WINGS)
def test_wing_imports_only_what_it_may(wing: str) -> None:
    offending = []
    for path in sorted((ROOT / wing).rglob("*.py")):
        for name in _agents_imports(path):
            if not name.startswith(ALLOWED[wing]) or name == "agents.cli":
                offending.append(f"{path.relative_to(ROOT.parent)} imports {name}")
    assert offending == []


def test_nothing_imports_the_cli() -> None:
    importers = [str(path) for path in ROOT.rglob("*.py") if path.name != "cli.py"
                 and any(name == "agents.cli" for name in _agents_imports(path))]
    assert importers == []
