"""The README's "Does the paper replicate?" section carries CLAIMS.md's verdicts word for word."""

from __future__ import annotations

import re
from pathlib import Path

from benchmarks.core.paths import REPO_ROOT
from benchmarks.reporting import claims

README = Path(REPO_ROOT, "README.md")
CLAIMS_MD = Path(REPO_ROOT, claims.CLAIMS_PATH)
SECTION = "## Does the paper replicate?"


def claims_verdicts() -> dict[str, str]:
    """Claim key -> verdict, from the verdict table of the committed CLAIMS.md."""
    rows = re.findall(r"^\| (C\d) \|.*\| ([^|]+) \|$", CLAIMS_MD.read_text(), flags=re.M)
    return {key: verdict.strip() for key, verdict in rows}


def readme_verdicts() -> dict[str, str]:
    """Claim key -> verdict, from the README section's ``- **Ck** ...: *verdict*.`` bullets
    (a bullet may wrap onto indented lines)."""
    text = README.read_text()
    start = text.index(SECTION)
    section = text[start : text.index("\n## ", start + len(SECTION))]
    bullets = re.findall(r"^- .*(?:\n  .*)*", section, flags=re.M)
    found = (
        re.fullmatch(r"- \*\*(C\d)\*\*.*: \*([^*]+)\*\.", " ".join(b.split())) for b in bullets
    )
    return dict(match.groups() for match in found if match)


def test_every_claim_has_its_verdict_in_both() -> None:
    keys = [claim.key for claim in claims.CLAIMS]
    assert sorted(claims_verdicts()) == sorted(keys)
    assert sorted(readme_verdicts()) == sorted(keys)


def test_the_readme_says_what_claims_md_says() -> None:
    assert readme_verdicts() == claims_verdicts()
