"""Every citation in the code and the docs points at something in this repository.

- A file path written in a docstring, comment or doc (``sim/imu.py``, ``docs/protocol.md``,
  ``firmware/core/robot.cpp``...) names a file that exists.
- ``docs/<page>.md#anchor`` names a heading of that page (GitHub's anchor for it).
- Nothing cites the physics notes the project was started from, which are not in the
  repository; docs/physics.md is the project's own account.
- docs/architecture.md names every module of app/ (by its path, or by its name on the
  line of its folder), so its map of app/ stays whole.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SEARCHED = ("app", "sim", "control", "benchmarks", "examples", "tests", "docs", "firmware",
            "static", "lessons")
TEXT = {".py", ".md", ".cpp", ".h", ".ino", ".sh", ".html", ".js", ".css"}
TOP_FILES = ("README.md", "BENCHMARKS.md", "dev.py")

PATH = re.compile(
    r"(?<![\w/.-])((?:app|sim|control|docs|firmware|benchmarks|tests|examples|static|lessons)"
    r"/[\w/.-]*\w\.(?:py|md|cpp|h|ino|html|js|css|sh))(?![\w-])(#[\w-]+)?")
OUTSIDE = "REFERENCE" + ".md"


def text_files() -> list[Path]:
    out = [ROOT / name for name in TOP_FILES if (ROOT / name).exists()]
    for top in SEARCHED:
        base = ROOT / top
        if base.exists():
            out += [p for p in sorted(base.rglob("*")) if p.suffix in TEXT and p.is_file()
                    and "build" not in p.relative_to(ROOT).parts]
    return out


def anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    found = set()
    in_code = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            in_code = not in_code
        m = None if in_code else re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            found.add(re.sub(r"[^\w\- ]", "", m.group(1).lower()).replace(" ", "-"))
    return found


FILES = text_files()


def citations() -> list[tuple[str, int, str, str | None]]:
    out = []
    for path in FILES:
        rel = str(path.relative_to(ROOT))
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            for m in PATH.finditer(line):
                out.append((rel, n, m.group(1), m.group(2)))
    return out


CITATIONS = citations()


def test_the_search_finds_the_citations_it_should():
    cited = {(c[2], c[3]) for c in CITATIONS}
    assert ("docs/physics.md", "#imu") in cited  # sim/imu.py's docstring
    assert anchors(ROOT / "docs/physics.md") >= {"pendulum", "motor", "wheel-speed", "sources"}


def test_every_cited_file_exists():
    missing = [f"{rel}:{n}: {target}" for rel, n, target, _ in CITATIONS
               if not (ROOT / target).exists() and "/build/" not in target]  # build outputs
    assert not missing, "citations of files that are not in the repository:\n" + "\n".join(missing)


@pytest.mark.parametrize("page", sorted({c[2] for c in CITATIONS if c[3] and c[2].endswith(".md")}))
def test_every_cited_anchor_is_a_heading_of_its_page(page):
    if not (ROOT / page).exists():
        pytest.fail(f"{page} is cited with an anchor but does not exist")
    have = anchors(ROOT / page)
    bad = [f"{rel}:{n}: {target}{anchor}" for rel, n, target, anchor in CITATIONS
           if target == page and anchor and anchor[1:] not in have]
    assert not bad, f"anchors that are not headings of {page}:\n" + "\n".join(bad)


def test_nothing_cites_notes_outside_the_repository():
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in FILES
            for n, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1)
            if OUTSIDE in line]
    assert not hits, f"{OUTSIDE} is not in the repository; cite docs/physics.md:\n" + "\n".join(hits)


def test_the_architecture_page_names_every_module_of_app():
    page = (ROOT / "docs/architecture.md").read_text(encoding="utf-8")
    lines = page.splitlines()

    def named(path: Path) -> bool:
        rel = str(path.relative_to(ROOT))
        if rel in page:
            return True
        folder = str(path.parent.relative_to(ROOT)) + "/"
        return any(f"`{folder}`" in line and f"`{path.stem}`" in line for line in lines)

    modules = sorted(p for p in (ROOT / "app").rglob("*.py")
                     if p.name != "__init__.py" or p.stat().st_size > 0)
    missing = [str(p.relative_to(ROOT)) for p in modules if not named(p)]
    assert not missing, "modules of app/ that docs/architecture.md does not name:\n" + "\n".join(missing)
