"""Every command line is a console script of pyproject.toml's [project.scripts], and its --help starts without
torch, Lightning, Hydra, OpenCV or SciPy (start-up time); every front door of mvsmamba.tools is one of them."""
import ast
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
#: the entry points' own tests cover these (their --help composes the config)
ENTRY_POINTS = {"mvsmamba-train", "mvsmamba-eval"}
HEAVY = ("torch", "lightning", "hydra", "cv2", "scipy")

#: calls every target as its console script does (no arguments, sys.argv set), in one process; prints, per script,
#: the exit status, the usage line and the heavy modules imported during its --help
HELP_ALL = """
import contextlib, importlib, io, json, sys
heavy, report = {heavy!r}, {{}}
for name, target in {targets!r}.items():
    module, function = target.split(":")
    sys.argv = [name, "--help"]
    before = {{m for m in heavy if m in sys.modules}}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            getattr(importlib.import_module(module), function)()
            code = "returned"
        except SystemExit as stop:
            code = stop.code
        except Exception as error:  # a missing target or a failing import: named in the assertion
            code = f"{{type(error).__name__}}: {{error}}"
    report[name] = {{"code": code, "usage": out.getvalue().splitlines()[:1],
                    "imported": sorted(m for m in heavy if m in sys.modules and m not in before)}}
print(json.dumps(report))
"""


@pytest.fixture(scope="module")
def helps():
    targets = {name: target for name, target in SCRIPTS.items() if name not in ENTRY_POINTS}
    done = subprocess.run([sys.executable, "-c", HELP_ALL.format(heavy=HEAVY, targets=targets)], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def test_every_script_is_named_after_its_module_and_the_train_and_eval_entry_points_are_there():
    assert ENTRY_POINTS <= set(SCRIPTS)
    for name, target in SCRIPTS.items():
        module, _, function = target.partition(":")
        if name not in ENTRY_POINTS:
            assert module == "mvsmamba.tools." + name.removeprefix("mvsmamba-").replace("-", "_"), name
            assert function in ("main", "cli"), target


def test_every_front_door_in_tools_is_a_console_script():
    listed = {target.partition(":")[0] for target in SCRIPTS.values()}
    for path in sorted((ROOT / "src" / "mvsmamba" / "tools").glob("*.py")):
        defined = {node.name for node in ast.parse(path.read_text()).body if isinstance(node, ast.FunctionDef)}
        if "main" in defined:
            assert f"mvsmamba.tools.{path.stem}" in listed, f"{path.name} has a main but no console script"


def test_every_help_exits_0_with_its_usage_and_without_torch(helps):
    for name, seen in helps.items():
        assert seen["code"] in (0, None), f"{name} --help: exit {seen['code']}"
        assert seen["usage"] and seen["usage"][0].startswith(f"usage: {name}"), f"{name}: {seen['usage']}"
    imported = {name: seen["imported"] for name, seen in helps.items() if seen["imported"]}
    assert imported == {}, f"--help imported {imported}"
