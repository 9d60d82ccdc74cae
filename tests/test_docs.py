"""The README and docs/ stay a front page and a set of pages that hold together: every relative
link resolves (file and heading anchor), the README stays short with its quickstart on the first
screen, its Python blocks compile and the environment one runs, and the CLI page names every
subcommand and flag that ``iapf-nav`` has."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from agents.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
#: the pages the README's docs section promises (helpers may add more)
PAGES = ("index", "environment", "scenarios", "planners", "learned", "benchmark", "cli",
         "performance")
MAX_README_LINES = 250
QUICKSTART_BY_LINE = 80

FENCE = re.compile(r"^(```|~~~)")
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    lines, inside = [], False
    for number, line in enumerate(text.splitlines(), start=1):
        if FENCE.match(line.strip()):
            inside = not inside
            continue
        if not inside:
            lines.append((number, line))
    return lines


def code_blocks(text: str, language: str) -> list[tuple[int, int, str]]:
    """(first line, closing fence's line, code) of each fenced block in ``language``."""
    blocks, start, body, kind = [], None, [], None
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if start is None and FENCE.match(stripped):
            start, kind, body = number, stripped[3:].strip(), []
        elif start is not None and FENCE.match(stripped):
            if kind == language:
                blocks.append((start, number, "\n".join(body) + "\n"))
            start = None
        elif start is not None:
            body.append(line)
    return blocks


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, markup and punctuation dropped (hyphens and
    underscores kept), spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text
    text = text.lower().replace("`", "").replace("*", "").replace("\\", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    found = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        match = HEADING.match(line)
        if not match:
            continue
        base = slug(match.group(2))
        count = seen.get(base, 0)
        seen[base] = count + 1
        found.add(base if count == 0 else f"{base}-{count}")
    return found


def relative_links(path: Path) -> list[tuple[int, str]]:
    links = []
    for number, line in prose_lines(path.read_text(encoding="utf-8")):
        for target in LINK.findall(re.sub(r"`[^`]*`", "", line)):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            links.append((number, target))
    return links


@pytest.mark.parametrize("page", PAGES)
def test_the_docs_pages_exist(page: str) -> None:
    assert (DOCS / f"{page}.md").is_file(), f"docs/{page}.md is missing"


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path: Path) -> None:
    broken = []
    for number, target in relative_links(path):
        file_part, _, anchor = target.partition("#")
        destination = (path.parent / file_part).resolve() if file_part else path
        if not destination.exists():
            broken.append(f"line {number}: {target} (no such file)")
        elif anchor and destination.suffix == ".md" and anchor not in anchors(destination):
            broken.append(f"line {number}: {target} (no heading #{anchor} in "
                          f"{destination.relative_to(ROOT)})")
    assert not broken, f"{path.relative_to(ROOT)}: " + "; ".join(broken)


def test_the_slug_follows_github() -> None:
    assert slug("The `iapf-nav` command line") == "the-iapf-nav-command-line"
    assert slug("RLlib, for more than one machine") == "rllib-for-more-than-one-machine"
    assert slug("Planner quality on 200 seeds") == "planner-quality-on-200-seeds"


def test_the_readme_is_a_front_page() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md: {len(lines)} lines, expected at most " \
                                           f"{MAX_README_LINES}"
    assert not any("pip install iapf-gym" in line or "pip install 'iapf-gym" in line
                   or 'pip install "iapf-gym' in line for line in lines), \
        "iapf-gym is not on PyPI: install from a clone (pip install -e .)"


def quickstart_blocks() -> list[tuple[int, int, str]]:
    text = README.read_text(encoding="utf-8")
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines, start=1) if line.strip() == "## Quickstart")
    end = next((i for i, line in enumerate(lines, start=1)
                if i > start and line.startswith("## ")), len(lines) + 1)
    return [block for block in code_blocks(text, "python") if start < block[0] < end]


def test_the_quickstart_is_on_the_first_screen() -> None:
    blocks = quickstart_blocks()
    assert blocks, "README.md: no python block under '## Quickstart'"
    last = max(closing for _, closing, _ in blocks)
    assert last <= QUICKSTART_BY_LINE, f"README.md: the quickstart ends on line {last}, " \
                                       f"expected by line {QUICKSTART_BY_LINE}"


@pytest.mark.parametrize("path", markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_python_blocks_compile(path: Path) -> None:
    for first, _, code in code_blocks(path.read_text(encoding="utf-8"), "python"):
        compile(code, f"{path.relative_to(ROOT)}:{first}", "exec")


def test_the_quickstart_environment_block_runs(tmp_path: Path) -> None:
    """The first quickstart block (the env alone) runs as a reader pastes it, in a fresh
    interpreter outside the repository."""
    first, _, code = quickstart_blocks()[0]
    assert "gym.make" in code
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, f"README.md:{first}: {done.stderr[-2000:]}"
    assert "(36,)" in done.stdout


def test_the_cli_page_names_every_subcommand_and_flag() -> None:
    text = (DOCS / "cli.md").read_text(encoding="utf-8")
    parser = build_parser()
    commands = next(action for action in parser._actions if action.dest == "command").choices
    headings = {match.group(2) for _, line in prose_lines(text)
                if (match := HEADING.match(line))}
    missing = []
    for name, subparser in commands.items():
        if name not in headings:
            missing.append(f"## {name}")
        for action in subparser._actions:
            missing += [f"{name} {flag}" for flag in action.option_strings
                        if flag not in ("-h", "--help") and f"`{flag}" not in text]
    assert not missing, f"docs/cli.md lacks: {', '.join(missing)}"
