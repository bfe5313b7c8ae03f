"""The product stands alone: nothing in the repository cites the developers' design notes.

The theory is in docs/theory.md and the contracts in docs/contracts.md; a user who clones
magfit has no other notes, so a citation of one (in code, tests, docs or the C core) is a
dead reference. Markdown links inside docs/ and the README must point at files that exist.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
#: The design notes that live outside the repository (spelled so this file does not match).
OUTSIDE = tuple(name + ".md" for name in ("ALGORITHMS", "DESIGN", "STYLE"))
TEXT = (".py", ".md", ".c", ".h", ".txt", ".toml", ".sh", ".cfg", ".json")


def _tracked() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    return [REPO / p for p in out if p.endswith(TEXT) or p == ".ci/run"]


def test_no_file_cites_a_note_outside_the_repository():
    hits = []
    for path in _tracked():
        text = path.read_text(encoding="utf-8", errors="replace")
        for name in OUTSIDE:
            hits += [
                f"{path.relative_to(REPO)}: {name}" for _ in re.finditer(re.escape(name), text)
            ]
    assert not hits, "cite docs/theory.md or docs/contracts.md instead: " + "; ".join(hits[:10])


def test_markdown_links_point_at_files_in_the_repository():
    broken = []
    pages = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
    # docs/real-data/template.md is rendered into docs/real-data.md: its links are relative
    # to the page it becomes, which the rendered page checks.
    for path in [p for p in pages if p.name != "template.md"]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", path.read_text(encoding="utf-8")):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (path.parent / target).exists():
                broken.append(f"{path.relative_to(REPO)} -> {target}")
    assert not broken, "; ".join(broken)
