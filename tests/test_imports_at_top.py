"""Imports sit at the top of their module, where the dependency graph can be read: an import inside a function must
say why in a comment on its line or the line above (an optional dependency, a CLI's start-up time, an import cycle)."""
import ast
import io
import tokenize
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "mvsmamba"


def comment_lines(source: str) -> set[int]:
    """The 1-based numbers of the lines that hold a comment (real comments: a '#' inside a string is not one)."""
    tokens = tokenize.generate_tokens(io.StringIO(source).readline)
    return {token.start[0] for token in tokens if token.type == tokenize.COMMENT}


def imports_without_reason(path: Path) -> list[tuple[int, str]]:
    """(line, statement's first line) of every import inside a function of ``path`` with no comment on its lines
    or on the line above."""
    source = path.read_text(encoding="utf-8")
    lines, comments = source.splitlines(), comment_lines(source)
    inside = {node for function in ast.walk(ast.parse(source))
              if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef))
              for node in ast.walk(function) if isinstance(node, (ast.Import, ast.ImportFrom))}
    return sorted((node.lineno, lines[node.lineno - 1].strip()) for node in inside
                  if not comments & set(range(node.lineno - 1, node.end_lineno + 1)))


def test_the_finder_reads_comments_not_strings(tmp_path):
    module = tmp_path / "module.py"
    module.write_text('def bare():\n    import json\n\n\ndef reasoned():\n    # here: an optional dependency\n'
                      '    import pycolmap\n    import open3d  # here: an optional dependency\n\n\n'
                      'def quoted():\n    text = "# not a comment"\n    import wandb\n')
    assert [line for line, _ in imports_without_reason(module)] == [2, 13]


def test_imports_inside_functions_say_why():
    offending = [f"src/mvsmamba/{path.relative_to(PACKAGE)}:{line}: {statement}"
                 for path in sorted(PACKAGE.rglob("*.py")) for line, statement in imports_without_reason(path)]
    if offending:
        pytest.fail(f"{len(offending)} import(s) inside functions without a comment saying why (move each to the "
                    "module's top, or say why not on its line or the line above: optional dependency, start-up "
                    "time, import cycle):\n" + "\n".join(offending), pytrace=False)
