"""Code says what it does, not what it was: no comment or docstring in mpajax/ names an issue, a date, a commit
or a load average (history goes to CHANGELOG.md and commit messages, measurements to benchmarks/ and docs/)."""

import io
import re
import tokenize
from pathlib import Path

import mpajax

ROOT = Path(mpajax.__file__).parent
HISTORY = re.compile(r"\bissues?\s+#?\d+|\b20\d\d-\d\d-\d\d\b|\bload( average)?( of| at)? ~?\d|"
                     r"\b(commit|on|at|since|before|after)\s+[0-9a-f]{7,12}\b(?![\w.])", re.IGNORECASE)


def texts(source: str):
    """(line, text) of every comment and every string that stands alone as a statement (docstrings)."""
    prev = tokenize.NEWLINE
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            yield tok.start[0], tok.string
        elif tok.type == tokenize.STRING and prev in (tokenize.NEWLINE, tokenize.NL, tokenize.INDENT,
                                                       tokenize.DEDENT):
            yield tok.start[0], tok.string
        if tok.type not in (tokenize.COMMENT,):
            prev = tok.type


def history_in(source: str) -> list[tuple[int, str]]:
    return [(n, m.group(0)) for n, t in texts(source) for m in HISTORY.finditer(t)]


def test_no_history_in_comments_and_docstrings():
    found = [f"{f.relative_to(ROOT.parent)}:{n}: {hit!r}" for f in sorted(ROOT.rglob("*.py"))
             for n, hit in history_in(f.read_text())]
    assert not found, "history in the code (move it to CHANGELOG.md, the docs or benchmarks/):\n" + "\n".join(found)


def test_the_scan_sees_each_kind():
    src = ('"""Fixed in issue 12."""\n'
           'x = 1  # measured 2026-12-16 at load average 5\n'
           'def f():\n    """Since 9696393 the maps keep C5."""\n'
           'y = "issue 3 in a plain string is data, not a comment"\n')
    hits = [h for _, h in history_in(src)]
    assert any("issue 12" in h for h in hits) and any("2026-12-16" in h for h in hits)
    assert any("load average 5" in h for h in hits) and any("9696393" in h for h in hits)
    assert not any("issue 3" in h for h in hits)
