"""The documentation's references hold: the model specification (docs/model.md) is the one that
code and docs cite, every section they cite exists, every relative link of the Markdown pages
leads to a file (and, into a Markdown page, to a heading), and the tables of docs/model.md
give the defaults the code has."""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import fields
from pathlib import Path

import pytest

from engagerl.models import DEFAULTS, MODELS
from engagerl.task import TaskConfig

ROOT = Path(__file__).resolve().parents[1]
MODEL_DOC = ROOT / "docs" / "model.md"
SCOPE = ("src", "tests", "docs", "benchmarks", "README.md")
THIS = Path(__file__).resolve()
# A specification outside the repository, which its readers cannot open (spelled in two
# pieces so that this file does not cite it).
UNPUBLISHED = "SPEC" + ".md"
OUTSIDE = "../" + "shared/"  # the folder it lives in, beside the checkout
CITATION = re.compile(r"docs/model\.md#([A-Za-z0-9_-]+)")
# Sections that code and the other pages are told to cite by name.
STABLE_ANCHORS = ("task", "one-step", "models", "meta-learning", "sigma-rules", "ktd-q",
                  "the-seven-models", "parameters", "head-pose-channel", "open-choices")


# ---------------------------------------------------------------------------------------
# Markdown helpers.
_FENCE = re.compile(r"^\s*(```|~~~)")
_HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$")
_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_REFDEF = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+\"[^\"]*\")?\s*$")
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) outside fenced code blocks."""
    out = []
    fence = None
    for i, line in enumerate(text.splitlines(), start=1):
        m = _FENCE.match(line)
        if m:
            if fence is None:
                fence = m.group(1)
            elif m.group(1) == fence:
                fence = None
            continue
        if fence is None:
            out.append((i, line))
    return out


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: its text, lower case, without punctuation other than
    hyphens and underscores, spaces turned into hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link counts by its text
    text = text.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a Markdown file (repeated headings get -1, -2, ... as on GitHub)."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(text: str) -> list[tuple[int, str]]:
    """(line number, target) of every inline link, image and link definition outside code."""
    out = []
    for i, line in prose_lines(text):
        bare = re.sub(r"`[^`]*`", "", line)  # code spans are not links
        m = _REFDEF.match(bare)
        if m:
            out.append((i, m.group(1)))
            continue
        out.extend((i, m.group(1)) for m in _LINK.finditer(bare))
    return out


def repo_files() -> list[Path]:
    """The files of SCOPE that git knows or would add (tracked, or new and not ignored)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout (git ls-files) to list the project's files")
    res = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *SCOPE],
        cwd=ROOT, capture_output=True, check=True)
    names = sorted({n for n in res.stdout.decode().split("\0") if n})
    return [ROOT / n for n in names if (ROOT / n).is_file()]


def text_of(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except FileNotFoundError:  # a new, untracked file removed since it was listed
        return None
    if b"\0" in data[:8192]:
        return None  # binary
    return data.decode("utf-8", errors="replace")


def markdown_pages() -> list[Path]:
    return [p for p in repo_files() if p.suffix == ".md"]


# ---------------------------------------------------------------------------------------
# The helpers against anchors worked out by hand (as GitHub renders them).
@pytest.mark.parametrize("heading, expected", [
    ("Task", "task"),
    ("Head-pose channel", "head-pose-channel"),
    ("KTD-Q", "ktd-q"),
    ("Q-learning and softmax", "q-learning-and-softmax"),
    ("The seven models", "the-seven-models"),
    ("`hp_map`: the estimate map", "hp_map-the-estimate-map"),
    ("Where it stands (seed 0), 27/40", "where-it-stands-seed-0-2740"),
    ("A [linked](x.md) heading", "a-linked-heading"),
])
def test_slug_is_githubs(heading: str, expected: str) -> None:
    assert slug(heading) == expected


def test_anchor_and_link_parsing(tmp_path: Path) -> None:
    page = tmp_path / "p.md"
    page.write_text("# Intro\n## Intro\n```\n# not a heading [x](nope.md)\n```\n"
                    "See [a](b.md#c), `[not](code.md)`, ![img](fig.png \"t\").\n"
                    "[ref]: other.md#x\n", encoding="utf-8")
    assert anchors(page) == {"intro", "intro-1"}
    assert links(page.read_text()) == [(6, "b.md#c"), (6, "fig.png"), (7, "other.md#x")]


# ---------------------------------------------------------------------------------------
# The repository.
def test_no_file_cites_the_unpublished_specification() -> None:
    """Readers of the project have docs/model.md, not the specification it was written from."""
    bad = []
    for path in repo_files():
        if path.resolve() == THIS:
            continue
        text = text_of(path)
        if text is None:
            continue
        for i, line in enumerate(text.splitlines(), start=1):
            if UNPUBLISHED in line or OUTSIDE in line:
                bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not bad, ("cite docs/model.md#<section> instead of a file outside the repository:\n"
                     + "\n".join(bad))


def test_model_doc_has_its_stable_sections() -> None:
    assert MODEL_DOC.is_file(), "docs/model.md, the model specification, is missing"
    missing = [a for a in STABLE_ANCHORS if a not in anchors(MODEL_DOC)]
    assert not missing, f"docs/model.md lacks the sections {missing}"


def test_every_cited_model_section_exists() -> None:
    """`docs/model.md#anchor` anywhere in code, tests, docs or benchmarks names a heading."""
    have = anchors(MODEL_DOC)
    cited: dict[str, list[str]] = {}
    for path in repo_files():
        text = text_of(path)
        if text is None or path.resolve() == THIS:
            continue
        for i, line in enumerate(text.splitlines(), start=1):
            for m in CITATION.finditer(line):
                cited.setdefault(m.group(1), []).append(f"{path.relative_to(ROOT)}:{i}")
    assert cited, "no file cites docs/model.md#<section>: the parser or the citations broke"
    missing = {a: where for a, where in cited.items() if a not in have}
    assert not missing, "\n".join(f"docs/model.md#{a} has no heading (cited at "
                                  f"{', '.join(w)})" for a, w in sorted(missing.items()))


def test_relative_links_of_markdown_pages_resolve() -> None:
    """Every relative link in README.md and the docs (all Markdown pages of the project) leads
    to an existing file; a link into a Markdown page with #anchor, to one of its headings."""
    pages = markdown_pages()
    assert ROOT / "README.md" in pages and MODEL_DOC in pages
    bad = []
    for page in pages:
        for i, target in links(page.read_text(encoding="utf-8")):
            if _SCHEME.match(target) or target.startswith("//"):
                continue  # http(s), mailto: not checked here
            path, _, anchor = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            where = f"{page.relative_to(ROOT)}:{i}: ({target})"
            if not dest.exists():
                bad.append(f"{where}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                bad.append(f"{where}: no heading #{anchor} in {dest.name}")
    assert not bad, "broken links:\n" + "\n".join(bad)


# ---------------------------------------------------------------------------------------
# The tables of docs/model.md against the code's single definitions.
def _table_rows(section: str) -> list[list[str]]:
    """Cells of the table rows under the heading whose anchor is `section` (to the next heading)."""
    rows = []
    inside = False
    for _, line in prose_lines(MODEL_DOC.read_text(encoding="utf-8")):
        m = _HEADING.match(line)
        if m:
            inside = slug(m.group(2)) == section
            continue
        if inside and line.startswith("|") and not re.match(r"^\|[\s|:-]+\|$", line):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def _number(cell: str) -> float:
    return float(cell.replace("`", ""))


def test_parameter_table_gives_the_code_defaults() -> None:
    rows = {r[0].strip("`"): r for r in _table_rows("parameters")[1:]}
    documented = {name: _number(r[2]) for name, r in rows.items()}
    for name, value in documented.items():
        assert name in DEFAULTS, f"docs/model.md#parameters lists unknown parameter {name}"
        assert value == DEFAULTS[name], (f"docs/model.md#parameters: {name} default {value}, "
                                         f"the code's {DEFAULTS[name]}")
    used = {p for m in MODELS.values() if m.number <= 7 for p in m.uses}
    assert used <= set(documented), f"undocumented parameters: {sorted(used - set(documented))}"


def test_model_table_names_the_seven_models() -> None:
    rows = _table_rows("the-seven-models")
    table = {int(r[0]): r[1].split("`")[1] for r in rows[1:] if r[0].isdigit() and len(r) == 6}
    assert table == {m.number: m.name for m in MODELS.values() if m.number <= 7}


def test_head_pose_table_gives_the_task_defaults() -> None:
    defaults = {f.name: f.default for f in fields(TaskConfig)}
    rows = _table_rows("head-pose-settings")[1:]
    assert len(rows) >= 8
    for row in rows:
        name, cell = row[0].strip("`"), row[1].strip("`")
        value = defaults[name]
        if isinstance(value, bool):
            assert cell == str(value), name
        elif isinstance(value, str):
            assert cell == repr(value), name
        elif isinstance(value, tuple):
            assert tuple(float(x) for x in cell.strip("()").split(",")) == value, name
        else:
            assert _number(cell) == value, name
