"""The documentation a user reads from a clone: every relative link in the README and docs/
resolves (the file, and the heading an anchor names), and nothing points outside the repository."""
import re
from pathlib import Path

import pytest

import taichi_quantum as tq

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(page: Path) -> set:
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return {slug(m.group(1)) for m in re.finditer(r"^#+\s+(.*)$", text, flags=re.M)}


def relative_links(page: Path):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    for target in LINK.findall(text):
        if not re.match(r"^[a-z]+:", target):  # http:, https:, mailto: are not checked here
            yield target


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page):
    assert page.exists()
    broken = []
    for target in relative_links(page):
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not broken


def test_nothing_points_outside_the_repository():
    outside = ("THEORY" + ".md", "../" + "shared")
    files = [p for p in ROOT.rglob("*") if p.suffix in (".py", ".md") and ".venv" not in p.parts
             and ".git" not in p.parts and p.is_file()]
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in files for n, line in enumerate(p.read_text().splitlines(), 1)
            if any(word in line for word in outside)]
    assert not hits


def test_the_theory_page_covers_every_integrator():
    """Each integrator of the registry has its row in the at-a-glance table."""
    text = (ROOT / "docs" / "theory.md").read_text()
    table = text[text.index("## At a glance"):text.index("## Force laws")]
    for name in tq.INTEGRATORS:
        assert f"| `{name}` |" in table, name


NUMBER = re.compile(r"\d[\d,]*(?:\.\d+)?(?:e[+-]?\d+)?")


def figure_blocks():
    """(cited file, text) of each README block between ``<!-- figures: PATH -->`` and
    ``<!-- /figures -->`` (code blocks left out: they hold commands, not figures)."""
    text = re.sub(r"```.*?```", "", (ROOT / "README.md").read_text(), flags=re.S)
    return re.findall(r"<!-- figures: (\S+) -->(.*?)<!-- /figures -->", text, flags=re.S)


def test_readme_figures_come_from_the_generated_files():
    """Every number in a README figures block stands in the generated file it cites, so the README
    cannot drift from what the report, the benchmarks or the test timing measured."""
    blocks = list(figure_blocks())
    assert len(blocks) >= 5
    missing = []
    for path, block in blocks:
        cited = set(NUMBER.findall((ROOT / path).read_text()))
        text = re.sub(r"\([^)]*\.(?:md|png|gif)[^)]*\)", "", block)  # links name files, not figures
        missing += [f"{path}: {n}" for n in NUMBER.findall(text) if n not in cited]
    assert not missing
