"""Imports sit at the top of their module, where the dependency graph can be read: an import inside a function must
say why in a comment on its line or the line above (an optional dependency, a CLI's start-up time, an import cycle);
one comment above a run of consecutive imports speaks for the run."""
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


def import_runs(function: ast.AST) -> list[list[ast.stmt]]:
    """The runs of consecutive import statements in every statement list inside ``function``."""
    runs = []
    for node in ast.walk(function):
        for field in ("body", "orelse", "finalbody"):
            statements = getattr(node, field, None)
            if not isinstance(statements, list):
                continue
            run: list[ast.stmt] = []
            for statement in statements + [None]:
                if isinstance(statement, (ast.Import, ast.ImportFrom)):
                    run.append(statement)
                elif run:
                    runs.append(run)
                    run = []
    return runs


def imports_without_reason(path: Path) -> list[tuple[int, str]]:
    """(line, statement's first line) of every import inside a function of ``path`` whose run of consecutive imports
    has no comment on its lines or on the line above its first."""
    source = path.read_text(encoding="utf-8")
    lines, comments = source.splitlines(), comment_lines(source)
    runs = {id(run[0]): run for function in ast.walk(ast.parse(source))
            if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)) for run in import_runs(function)}
    return sorted((node.lineno, lines[node.lineno - 1].strip()) for run in runs.values()
                  if not comments & set(range(run[0].lineno - 1, run[-1].end_lineno + 1)) for node in run)


def test_the_finder_reads_comments_not_strings(tmp_path):
    module = tmp_path / "module.py"
    module.write_text('def bare():\n    import json\n\n\ndef reasoned():\n    # here: an optional dependency\n'
                      '    import pycolmap\n    import open3d\n    x = 1\n    import open3d  # an optional dependency\n\n\n'
                      'def quoted():\n    text = "# not a comment"\n    import wandb\n    import json\n')
    assert [line for line, _ in imports_without_reason(module)] == [2, 15, 16]


def test_imports_inside_functions_say_why():
    offending = [f"src/mvsmamba/{path.relative_to(PACKAGE)}:{line}: {statement}"
                 for path in sorted(PACKAGE.rglob("*.py")) for line, statement in imports_without_reason(path)]
    if offending:
        pytest.fail(f"{len(offending)} import(s) inside functions without a comment saying why (move each to the "
                    "module's top, or say why not on its line or the line above: optional dependency, start-up "
                    "time, import cycle):\n" + "\n".join(offending), pytrace=False)
