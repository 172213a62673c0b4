"""The documentation holds together: a short README that leads to docs/index.md, no dead links, every page in
the index, every doc section that code or docs cite still there, the equation table naming functions that
exist, and no history (issue numbers, dates, commit hashes) in the README or in a heading. Plain text, no
network, no JAX: well under a second."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = sorted(DOCS.glob("*.md"))
MARKDOWN = [README, *PAGES]
# where code, tests, scripts and docs cite a doc page
CITING = [*MARKDOWN, ROOT / "CHANGELOG.md", *(ROOT / "hardware").glob("*.md"),
          *(p for d in ("mpajax", "tests", "experiments", "benchmarks", "tools") for p in (ROOT / d).rglob("*.py"))]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
HISTORY = re.compile(r"\bissue [0-9]+"  # an issue number
                     r"|\b20[0-9]{2}-[0-9]{2}-[0-9]{2}\b"  # a date
                     r"|\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b")  # a commit hash


def _without_code_blocks(text: str) -> str:
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def _headings(text: str) -> list[str]:
    return [m.group(1).strip() for m in re.finditer(r"^#{1,6} +(.+)$", _without_code_blocks(text), re.M)]


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.lower()).replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for h in _headings(path.read_text()):
        s = _slug(h)
        out.add(s if s not in seen else f"{s}-{seen[s]}")
        seen[s] = seen.get(s, 0) + 1
    return out


def _sections(path: Path) -> list[str]:
    """Names a citation may give: the headings and the bold lead-ins of paragraphs and list items."""
    text = path.read_text()
    bold = re.findall(r"(?:^|\n)\s*(?:- )?\*\*(.+?)\*\*", text)
    return [re.sub(r"[`*]", "", s).strip().rstrip(".:").lower() for s in _headings(text) + bold]


def test_readme_is_short_and_leads_to_the_index():
    text = README.read_text()
    assert len(text.splitlines()) <= 150, f"README.md has {len(text.splitlines())} lines (at most 150)"
    assert "](docs/index.md)" in text
    assert "](docs/figures/fig6.png)" in text, "the README shows the Fig. 6 image"


def test_every_relative_link_resolves():
    broken = []
    for page in MARKDOWN:
        for target in LINK.findall(_without_code_blocks(page.read_text())):
            if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
                continue
            file, _, anchor = target.partition("#")
            dest = (page.parent / file).resolve() if file else page
            if not dest.exists():
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                broken.append(f"{page.relative_to(ROOT)}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_the_index_lists_every_page():
    index = (DOCS / "index.md").read_text()
    missing = [p.name for p in PAGES if p.name != "index.md" and f"]({p.name})" not in index]
    assert not missing, f"docs/index.md does not list {missing}"


def test_cited_doc_sections_exist():
    """`docs/sweep.md, "Fixed-step maps"` in a docstring or an error message, or `[sweep.md](sweep.md), "..."` in
    a page: the file exists and one of its headings or bold lead-ins starts with the quoted name."""
    quoted = r"""(?:"([^"\n]{3,80})"|'([^'\n]{3,80})')"""
    in_code = re.compile(r"\bdocs/([A-Za-z_]+\.md)(?:(?:,\s*|\s+\(?|\s*\()" + quoted + ")?")
    in_docs = re.compile(r"\]\(([a-z_]+\.md)\)(?:,?\s+" + quoted + ")?")
    problems = []
    for src in CITING:
        text = re.sub(r"\s+", " ", src.read_text())
        for m in [*in_code.finditer(text), *(in_docs.finditer(text) if src.parent == DOCS else ())]:
            page = DOCS / m.group(1)
            if not page.exists():
                problems.append(f"{src.relative_to(ROOT)}: docs/{m.group(1)} does not exist")
                continue
            name = (m.group(2) or m.group(3) or "").replace("`", "").strip().lower()
            if name and not any(s.startswith(name) for s in _sections(page)):
                problems.append(f'{src.relative_to(ROOT)}: docs/{m.group(1)} has no section "{name}"')
    assert not problems, "\n".join(problems)


def test_no_history_in_the_readme_or_a_heading():
    found = [f"README.md:{i}: {line}" for i, line in enumerate(README.read_text().splitlines(), 1)
             if HISTORY.search(line)]
    found += [f"{p.name}: {h}" for p in PAGES for h in _headings(p.read_text()) if HISTORY.search(h)]
    assert not found, "\n".join(found)


def test_the_equation_table_names_functions_that_exist():
    section = (DOCS / "index.md").read_text().split("## Where each equation lives", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in section.splitlines() if r.startswith("| ") and "`mpajax/" in r]
    assert len(rows) >= 15
    missing = []
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        module, names = cells[2].strip("`"), re.findall(r"`([^`]+)`", cells[3])
        tree = ast.parse((ROOT / module).read_text())
        defined = {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        missing += [f"{module}: {n}" for n in names if n not in defined]
    assert not missing, f"docs/index.md names functions that do not exist: {missing}"
