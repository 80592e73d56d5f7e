"""The shape of the code base (DESIGN §2, §7): every ``DESIGN §n`` citation points at a heading of docs/design.md."""

from __future__ import annotations

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "docs" / "design.md"

# Folders that are not the project's own text (virtual environments, caches, build output).
_SKIP_DIRS = {".git", ".venv", "venv", "build", "dist", "node_modules", "__pycache__", ".ruff_cache",
              ".mypy_cache", ".pytest_cache", ".hypothesis"}
_TEXT_SUFFIXES = {".py", ".md", ".toml", ".cfg", ".txt", ".rst", ".yaml", ".yml"}

# "DESIGN §1", "DESIGN §1, §3", "DESIGN §6.2 and §5" — the citation and the section numbers chained after it.
_CITATION = re.compile(r"DESIGN\s+(§\d+(?:\.\d+)*(?:(?:\s*,\s*|\s+and\s+)§\d+(?:\.\d+)*)*)")
_SECTION = re.compile(r"§(\d+(?:\.\d+)*)")
_HEADING = re.compile(r"^#{1,6}\s+§(\d+(?:\.\d+)*)\s", re.MULTILINE)


def _project_text_files() -> list[Path]:
    files = []
    for folder, dirs, names in os.walk(ROOT):
        dirs[:] = [d for d in dirs if d not in _SKIP_DIRS and not d.endswith(".egg-info")]
        files += [Path(folder, n) for n in names if Path(n).suffix in _TEXT_SUFFIXES or n == "Makefile"]
    return files


def design_sections(text: str) -> set[str]:
    """The section numbers of the numbered headings (``## §6.2 Title`` → ``"6.2"``)."""
    return set(_HEADING.findall(text))


def design_citations(text: str) -> list[str]:
    """Every section number cited as ``DESIGN §n`` (chained ``§m`` after a comma or "and" included)."""
    return [n for chain in _CITATION.findall(text) for n in _SECTION.findall(chain)]


def test_citation_parser_reads_chains_and_headings():
    assert design_citations("see DESIGN §1, §3 and DESIGN §6.2 and §5; not §4") == ["1", "3", "6.2", "5"]
    assert design_sections("# t\n## §1 Problem\n### §2.1 Layout\n##§3 no space\n") == {"1", "2.1"}


def test_every_design_citation_resolves_to_a_heading():
    sections = design_sections(DESIGN.read_text(encoding="utf-8"))
    assert {"1", "2", "3", "4", "5"} <= sections
    dangling = []
    for path in _project_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number in design_citations(text):
            if number not in sections:
                dangling.append(f"{path.relative_to(ROOT)}: DESIGN §{number}")
    assert not dangling, "citations with no heading in docs/design.md: " + ", ".join(sorted(set(dangling)))
