"""The README and the docs pages run as written, and their links lead somewhere.

Every ```python block of ``README.md`` and of ``docs/*.md`` is run, in the order it appears, each
in a fresh namespace: every block is written to stand alone (its own imports, its own env), so a
reader can paste any one of them. Blocks run in a temporary working folder, since some save
files. A block that imports an optional package (Stable-Baselines3, MuJoCo) is skipped only when
that package is missing; CI installs ``.[all,ray]``, so there they run. Blocks in ```text or
```bash are not run.

Every relative link in ``README.md``, ``CHANGELOG.md`` and ``docs/*.md`` must point to a file or
folder that exists, and a ``#fragment`` into a markdown file to one of its headings.
"""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
LINKED_PAGES = [*PAGES, ROOT / "CHANGELOG.md"]

FENCE = re.compile(r"^```(\w*)\n(.*?)^```", flags=re.S | re.M)
# Optional packages a block may need: (the import that reveals the need, the module to require).
OPTIONAL = {
    "stable_baselines3": "stable_baselines3",
    "cbd_wrappers.sb3": "stable_baselines3",
    "mujoco": "mujoco",
}


def python_blocks(page: Path) -> list[tuple[int, str]]:
    """(line number, code) of each ```python block of ``page``, in order."""
    text = page.read_text(encoding="utf-8")
    return [
        (text.count("\n", 0, m.start()) + 1, m.group(2))
        for m in FENCE.finditer(text)
        if m.group(1) == "python"
    ]


BLOCKS = [
    pytest.param(page, line, code, id=f"{page.relative_to(ROOT)}:{line}")
    for page in PAGES
    for line, code in python_blocks(page)
]


def test_quickstart_runs(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = python_blocks(README)
    assert blocks, "the README has no python quickstart"
    exec(compile(blocks[0][1], "README quickstart", "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out
    assert "'category'" in out and "'prior'" in out
    assert len(out.strip().splitlines()) == 1 + 8  # info["cbd"], then one line per category


def test_every_page_with_python_is_collected():
    assert len(BLOCKS) >= 3, "the README lost its python examples"


@pytest.mark.parametrize(("page", "line", "code"), BLOCKS)
def test_python_block_runs(page, line, code, tmp_path, monkeypatch):
    for needs, module in OPTIONAL.items():
        if re.search(rf"^\s*(from|import)\s+{re.escape(needs)}\b", code, flags=re.M):
            pytest.importorskip(module)
    monkeypatch.chdir(tmp_path)
    where = f"{page.relative_to(ROOT)}, block at line {line}"
    exec(compile(code, where, "exec"), {"__name__": "__main__"})


# ---------------------------------------------------------------------------- links

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def without_code(text: str) -> str:
    """The text without fenced blocks and inline code, where brackets are not links."""
    text = FENCE.sub("", text)
    return re.sub(r"`[^`\n]*`", "", text)


def heading_anchors(page: Path) -> set[str]:
    """GitHub's anchors for the headings of ``page``."""
    anchors = set()
    for line in without_code(page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            title = m.group(1).replace("`", "").lower()
            anchors.add(re.sub(r"[^\w\- ]", "", title).replace(" ", "-"))
    return anchors


def relative_links(page: Path) -> list[str]:
    # Dropping inline code leaves a link whose text is code, [`x`](y), as the link [](y).
    text = without_code(page.read_text(encoding="utf-8"))
    return [
        target
        for target in LINK.findall(text)
        if not re.match(r"^[a-z][a-z0-9+.-]*:", target)  # http:, https:, mailto:
    ]


@pytest.mark.parametrize("page", LINKED_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(page):
    assert page.exists(), f"{page.relative_to(ROOT)} is missing"
    broken = []
    for target in relative_links(page):
        path, _, fragment = unquote(target).partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target} (no such file)")
        elif fragment and dest.suffix == ".md" and fragment not in heading_anchors(dest):
            broken.append(f"{target} (no heading #{fragment} in {dest.name})")
    assert not broken, f"{page.relative_to(ROOT)}: broken links: {broken}"


def test_link_checker_sees_links():
    links = relative_links(README)
    assert "docs/results.md" in links and "LICENSE" in links
