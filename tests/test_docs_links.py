"""Every link in the README and in docs/*.md leads somewhere: a relative file exists, and an
``#anchor`` names a heading (as GitHub spells its anchor) or an ``<a id>`` of the file it points into."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\((?P<target>[^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def github_anchor(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation but hyphens dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    text = FENCE.sub("", page.read_text())
    found = {github_anchor(m[1]) for m in re.finditer(r"^#+ (.+)$", text, re.M)}
    return found | set(re.findall(r'<a id="([^"]+)"></a>', text))


def links(page: Path) -> list[str]:
    return [m["target"] for m in LINK.finditer(FENCE.sub("", page.read_text()))]


def test_github_anchor_spells_headings_as_github_does():
    assert github_anchor("Learned controllers (SAC)") == "learned-controllers-sac"
    assert github_anchor("The mirror, measured") == "the-mirror-measured"
    assert github_anchor("Per-step cost of earlier files") == "per-step-cost-of-earlier-files"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_link_resolves(page):
    broken = []
    for target in links(page):
        if re.match(r"[a-z]+:", target):  # https:, mailto: - not ours to check offline
            continue
        path, _, anchor = target.partition("#")
        into = (page.parent / path).resolve() if path else page
        if not into.exists():
            broken.append(f"{target} (no file {into.relative_to(ROOT) if into.is_relative_to(ROOT) else into})")
        elif anchor and into.suffix == ".md" and anchor not in anchors(into):
            broken.append(f"{target} (no heading or <a id> {anchor!r} in {into.name})")
    assert not broken, f"{page.name}: broken links:\n" + "\n".join(broken)
