"""The documentation a user reads from a clone: every relative link in the README and docs/
resolves (the file, and the heading an anchor names), nothing points outside the repository, and
the README is short, with its figures only in the blocks that a committed run rewrites."""
import re
from pathlib import Path

import pytest

import taichi_quantum as tq
from taichi_quantum.bench import readme

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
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


#: A tracker issue by number ("issue N's bound"): a user of the package cannot look it up.
TRACKER = re.compile(r"(?i)\bissues? \d")


def test_no_tracker_numbers_in_what_a_user_reads():
    """README, docs, the package, the scenes and the tests name each target and bug by what it is."""
    files = [ROOT / "README.md"] + [p for folder in ("docs", "taichi_quantum", "scenes", "tests")
                                    for p in sorted((ROOT / folder).rglob("*")) if p.suffix in (".py", ".md", ".txt")]
    hits = [f"{p.relative_to(ROOT)}:{n}" for p in files for n, line in enumerate(p.read_text().splitlines(), 1)
            if TRACKER.search(line)]
    assert not hits


def test_the_walks_name_code_that_exists():
    """docs/architecture.md's two walks name the code they pass through (``Class.member`` or
    ``module.member``) and its files (``(name.py)``): each must exist, so a rename cannot leave a
    walk pointing at nothing."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    walks = text[text.index("## Two walks through the code"):text.index("## The engine, file by file")]
    sources = {path: path.read_text() for path in (ROOT / "taichi_quantum").rglob("*.py")}
    named = re.findall(r"`(\w+)\.(\w+)`", walks)
    assert len(named) >= 15, named
    for owner, member in named:
        homes = [source for path, source in sources.items()
                 if path.name == f"{owner}.py" or re.search(rf"^class {owner}\b", source, re.M)]
        assert homes, f"{owner} (in {owner}.{member}) is no class or module of the engine"
        assert any(re.search(rf"^\s*(def|class) {member}\b|^\s*{member}\s*=", home, re.M) for home in homes), \
            f"{owner}.{member} is not defined"
    for file in re.findall(r"\((\w+\.py)[;)]", walks):
        assert any(path.name == file for path in sources), file


def test_the_theory_page_covers_every_integrator():
    """Each integrator of the registry has its row in the at-a-glance table."""
    text = (ROOT / "docs" / "theory.md").read_text()
    table = text[text.index("## At a glance"):text.index("## Force laws")]
    for name in tq.INTEGRATORS:
        assert f"| `{name}` |" in table, name


NUMBER = re.compile(r"\d[\d,]*(?:\.\d+)?(?:e[+-]?\d+)?")
BLOCK = re.compile(r"<!-- figures: (\S+) -->\n(.*?)<!-- /figures -->", flags=re.S)
#: A number with a unit of time or of rate: what goes stale when the code or the machine changes.
TIMED = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?(?:e[+-]?\d+)?(?:-\d[\d,.]*)?\s?"
                   r"(?:ns|µs|us|ms|s|min|h|seconds?|minutes?|hours?|Hz|fps|frames/s|[a-z]+/s|/s)(?![\w/])")
README_MAX_LINES = 160


def figure_blocks(text: str) -> list:
    """(cited file, text) of each block between ``<!-- figures: PATH -->`` and ``<!-- /figures -->``."""
    return BLOCK.findall(text)


def timed_outside_blocks(text: str) -> list:
    """The numbers with a unit of time or rate in ``text`` outside its generated blocks."""
    return TIMED.findall(BLOCK.sub("", text))


def test_the_readme_is_short():
    assert len(README.read_text().splitlines()) <= README_MAX_LINES


def test_no_timing_in_the_readme_outside_a_generated_block():
    """Figures that go stale (a time, a rate) stand only in the blocks a committed run rewrites;
    prose and commands (code blocks too) hold none."""
    assert not timed_outside_blocks(README.read_text())


def test_the_timing_check_finds_what_it_should():
    for text in ("a tick costs 6.56 us", "13.0 frames/s", "1.44-2.27 s to the first frame", "in 2 ms", "44,000 /s",
                 "1.67e+06 particles/s", "at 240 Hz", "3 seconds"):
        assert timed_outside_blocks(text), text
    for text in ("36x27 cloth", "Python 3.11", "2 CPUs", "k1=0.1", "1 / 60", "3-D", "2,048 charges",
                 "<!-- figures: docs/benchmarks.md -->\n4.08 ns\n<!-- /figures -->"):
        assert not timed_outside_blocks(text), text


def test_the_benchmark_figures_are_the_committed_runs():
    """The README's benchmark block is what ``python -m taichi_quantum.bench`` writes from the
    committed docs/benchmarks.md (``--readme-only`` rewrites it without measuring)."""
    blocks = dict(figure_blocks(README.read_text()))
    assert "docs/benchmarks.md" in blocks
    expected = readme.figures((ROOT / "docs" / "benchmarks.md").read_text())
    assert blocks["docs/benchmarks.md"].strip("\n") == expected, \
        "README.md is stale: run python -m taichi_quantum.bench --readme-only"


def test_other_readme_figures_come_from_the_files_they_cite():
    """Every number in any other figures block stands in the generated file it cites."""
    missing = []
    for path, block in figure_blocks(README.read_text()):
        if path != "docs/benchmarks.md":
            cited = set(NUMBER.findall((ROOT / path).read_text()))
            text = re.sub(r"\([^)]*\.(?:md|png|gif)[^)]*\)", "", block)  # links name files, not figures
            missing += [f"{path}: {n}" for n in NUMBER.findall(text) if n not in cited]
    assert not missing
