"""The notebooks: their committed outputs show every figure as an image, and they run from top to
bottom at reduced size (``IAPF_NOTEBOOK_QUICK=1``) without errors, again showing every figure.

A cell *makes a figure* when its source builds a matplotlib figure (:data:`FIGURE_SOURCE`) or
one of its outputs is a figure's text repr (``<Figure size 800x350 with 1 Axes>``, what a bare
figure shows without an image formatter). Such a cell must have an ``image/png`` output, and no
output anywhere may carry that repr.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
NAMES = ["01_reproduce_paper.ipynb", "02_benchmark.ipynb", "03_ppo_vs_iapf.ipynb"]

#: source that builds a matplotlib figure: the object API, pyplot, the project's figure helpers
FIGURE_SOURCE = re.compile(
    r"\bFigure\(|\bplt\.(?:subplots|figure|subplot_mosaic)\(|\.subplots\(|\bfigure3\("
    r"|\bsuccess_vs_difficulty\("
)
FIGURE_REPR = "<Figure size"


def _text(value: Any) -> str:
    """A notebook field that is a string or a list of lines, as one string."""
    return "".join(value) if isinstance(value, list) else str(value)


def _output_texts(output: Mapping[str, Any]) -> list[str]:
    texts = [_text(output["text"])] if "text" in output else []
    if "text/plain" in output.get("data", {}):
        texts.append(_text(output["data"]["text/plain"]))
    return texts


def makes_figure(cell: Mapping[str, Any]) -> bool:
    """Whether a code cell makes a figure (see the module docstring)."""
    if FIGURE_SOURCE.search(_text(cell.get("source", ""))):
        return True
    return any(FIGURE_REPR in text for output in cell.get("outputs", [])
               for text in _output_texts(output))


def figure_problems(notebook: Mapping[str, Any]) -> list[str]:
    """What is wrong with a notebook's figure outputs: figure cells without an ``image/png``
    output, and outputs that show a figure's text repr. Empty when all is well."""
    problems = []
    for index, cell in enumerate(notebook["cells"]):
        if cell["cell_type"] != "code":
            continue
        outputs = cell.get("outputs", [])
        if makes_figure(cell) and not any("image/png" in output.get("data", {})
                                          for output in outputs):
            problems.append(f"cell {index}: makes a figure but has no image/png output")
        if any(FIGURE_REPR in text for output in outputs for text in _output_texts(output)):
            problems.append(f"cell {index}: an output shows a figure's text repr "
                            f"({FIGURE_REPR} ...)")
    return problems


def _code_cell(source: str, outputs: list[dict[str, Any]]) -> dict[str, Any]:
    return {"cell_type": "code", "source": source, "outputs": outputs}


def test_figure_problems_flags_bare_figures_and_missing_images() -> None:
    repr_text, png = "<Figure size 800x350 with 1 Axes>", "iVBORw0KGgo="
    bare = {"output_type": "execute_result", "data": {"text/plain": repr_text}}
    both = {"output_type": "execute_result", "data": {"image/png": png, "text/plain": repr_text}}
    image = {"output_type": "display_data",
             "data": {"image/png": png, "text/plain": "<IPython.core.display.Image object>"}}
    notebook = {"cells": [
        {"cell_type": "markdown", "source": "figure = Figure()"},
        _code_cell("figure = Figure(figsize=(8, 3.5))\nfigure", [bare]),
        _code_cell("x = 1", [bare]),
        _code_cell("ax = figure.subplots()\nshow(figure)", []),
        _code_cell("figure = Figure()\nfigure", [both]),
        _code_cell("figure = Figure()\nshow(figure)", [image]),
        _code_cell("print(1)", [{"output_type": "stream", "name": "stdout", "text": "1\n"}]),
    ]}
    problems = figure_problems(notebook)
    assert [problem.split(":")[0] for problem in problems] == [
        "cell 1", "cell 1", "cell 2", "cell 2", "cell 3", "cell 4"]
    assert "no image/png" in problems[0] and FIGURE_REPR in problems[1]


@pytest.mark.parametrize("name", NAMES)
def test_committed_notebook_shows_figures_as_images(name: str) -> None:
    """The notebook as committed (no execution): every figure cell has its image."""
    notebook = json.loads((NOTEBOOKS / name).read_text(encoding="utf-8"))
    assert any(makes_figure(cell) for cell in notebook["cells"] if cell["cell_type"] == "code")
    assert figure_problems(notebook) == []


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("IAPF_NOTEBOOK_QUICK", "1")
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    for cell in notebook.cells:  # what the run must produce, not what is committed
        if cell.cell_type == "code":
            cell.outputs = []
    client = nbclient.NotebookClient(
        notebook, timeout=300, kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    client.execute()
    errors = [output for cell in notebook.cells if cell.cell_type == "code"
              for output in cell.get("outputs", []) if output.get("output_type") == "error"]
    assert not errors
    assert figure_problems(notebook) == []
