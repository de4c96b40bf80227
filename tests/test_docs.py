"""The docs conventions of docs/ARCHITECTURE.md §4, checked on the source (nothing imported).

* configs, comments and docstrings carry no dates and no issue numbers: dated measurements live in
  docs/NOTEBOOK.md, current ones in the cards docs/RESULTS.md and docs/BENCHMARKS.md;
* every place that cites a card section ("docs/RESULTS.md §0b", 'docs/BENCHMARKS.md, "Inference"')
  finds it there.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

#: An ISO date (2026-12-17) or an issue reference (issue 13, docs issue 13, issue #13).
FORBIDDEN = re.compile(r"\b(?:19|20)\d{2}-\d{2}-\d{2}\b|\bissues?\s*#?\d+", re.IGNORECASE)


def _config_files() -> list[Path]:
    return sorted((ROOT / "configs").rglob("*.yaml"))


def _python_files() -> list[Path]:
    return sorted(
        [*(ROOT / "hvnet").rglob("*.py"), *(ROOT / "scripts").glob("*.py"), *(ROOT / "examples").glob("*.py")]
    )


def _docstring_nodes(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    yield body[0].value


def comments_and_docstrings(path: Path) -> list[tuple[int, str]]:
    """(line, text) of every comment and docstring of a Python file."""
    source = path.read_text()
    out = [(n.lineno, n.value) for n in _docstring_nodes(ast.parse(source, filename=str(path)))]
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT:
            out.append((tok.start[0], tok.string))
    return out


def _offences(items) -> list[str]:
    return [f"{where}: {m.group(0)!r}" for where, text in items for m in FORBIDDEN.finditer(text)]


def test_the_pattern_catches_what_it_should():
    for bad in ("until 2026-12-17 the ring", "docs issue 13", "(issue #4)", "Issues 2 and 3"):
        assert FORBIDDEN.search(bad), bad
    for ok in ("${now:%Y-%m-%d_%H-%M-%S}", "the issue is the roll", "ISO 8601", "2 600 steps", "1-5 min"):
        assert not FORBIDDEN.search(ok), ok


def test_configs_carry_no_dates_or_issue_numbers():
    files = _config_files()
    assert len(files) > 10
    items = [
        (f"{p.relative_to(ROOT)}:{i}", line) for p in files for i, line in enumerate(p.read_text().splitlines(), 1)
    ]
    assert not _offences(items), "dates / issue numbers belong in docs/NOTEBOOK.md:\n" + "\n".join(_offences(items))


def test_comments_and_docstrings_carry_no_dates_or_issue_numbers():
    files = _python_files()
    assert len(files) > 50
    items = [(f"{p.relative_to(ROOT)}:{line}", text) for p in files for line, text in comments_and_docstrings(p)]
    assert not _offences(items), "dates / issue numbers belong in docs/NOTEBOOK.md:\n" + "\n".join(_offences(items))


def test_the_scanner_sees_comments_and_docstrings(tmp_path):
    f = tmp_path / "m.py"
    f.write_text('"""Module, 2026-12-17."""\n\n\ndef f():\n    """issue 13"""\n    return "2026-12-17"  # issue 2\n')
    found = _offences((line, text) for line, text in comments_and_docstrings(f))
    assert found == ["1: '2026-12-17'", "5: 'issue 13'", "6: 'issue 2'"]  # the string literal is code, not prose


def _citing_texts() -> list[tuple[str, str]]:
    paths = [*_python_files(), *_config_files(), *sorted((ROOT / "tests").rglob("*.py"))]
    paths += [ROOT / "README.md", ROOT / "scripts" / "gpu_full_scale.sh", *sorted(DOCS.glob("*.md"))]
    return [(str(p.relative_to(ROOT)), p.read_text()) for p in paths if p.is_file() and p != Path(__file__)]


def _headings(path: Path) -> list[str]:
    return [line.lstrip("#").strip() for line in path.read_text().splitlines() if line.startswith("#")]


@pytest.mark.parametrize("card", ["RESULTS", "BENCHMARKS"])
def test_every_cited_card_section_exists(card):
    text = (DOCS / f"{card}.md").read_text()
    headings = _headings(DOCS / f"{card}.md")
    missing, cited = [], 0
    for where, source in _citing_texts():
        marks = re.findall(rf"{card}\.md §([0-9][0-9a-z-]*)", source)
        titles = re.findall(rf'{card}\.md,?\s*(?:#\s*)?"([^"\n]+)"', source)
        cited += len(marks) + len(titles)
        missing += [f"{where}: §{m}" for m in marks if not re.search(rf"§{re.escape(m)}(?![0-9a-z-])", text)]
        missing += [f"{where}: {t!r}" for t in titles if not any(h.startswith(t) for h in headings)]
    assert cited > 3
    assert not missing, f"cited but not in docs/{card}.md:\n" + "\n".join(missing)
