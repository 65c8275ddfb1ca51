"""Every command-line tool: its help names the command users type, documents every option with its default, takes
Hydra overrides the same way (--override KEY=VALUE), and --help never does the tool's work."""
import argparse
import importlib
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mvsmamba.ssm import cpu_kernel
from mvsmamba.tools import bench, memory_soak, soak

#: console script -> the main(argv) of its module (train and eval: the tests below)
TOOLS = {name: importlib.import_module(target.partition(":")[0]).main
         for name, target in tomllib.loads((Path(__file__).resolve().parents[2] / "pyproject.toml").read_text())
         ["project"]["scripts"].items() if name not in ("mvsmamba-train", "mvsmamba-eval")}


def help_text(main, capsys) -> str:
    with pytest.raises(SystemExit) as stop:
        main(["--help"])
    assert stop.value.code == 0
    return capsys.readouterr().out


def parser_of(main, monkeypatch) -> argparse.ArgumentParser:
    """The parser a tool's main builds (caught when it parses --help)."""
    caught = []
    parse = argparse.ArgumentParser.parse_args
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args",
                        lambda self, *a, **k: caught.append(self) or parse(self, *a, **k))
    with pytest.raises(SystemExit):
        main(["--help"])
    return caught[0]


def actions(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from actions(sub)
        elif not isinstance(action, argparse._HelpAction) and action.help != argparse.SUPPRESS:
            yield parser, action


@pytest.mark.parametrize("command", sorted(TOOLS))
def test_help_names_the_command_and_explains_every_option(command, capsys, monkeypatch):
    monkeypatch.setattr(cpu_kernel, "build", lambda **_: pytest.fail("--help built the kernel"))
    text = help_text(TOOLS[command], capsys)
    assert text.startswith(f"usage: {command}")
    assert not re.search(r"#\d", text), "issue numbers in the help"
    assert not re.search(r"\(default[^)]*\)\s+\(default", text), "an option shows two defaults"
    for parser, action in actions(parser_of(TOOLS[command], monkeypatch)):
        name = "/".join(action.option_strings) or action.dest
        assert action.help, f"{command} {name} has no help text"
        shows_default = parser.formatter_class is argparse.ArgumentDefaultsHelpFormatter or "default" in action.help
        if action.option_strings and action.default not in (None, False, argparse.SUPPRESS):
            assert shows_default, f"{command} {name} does not show its default {action.default!r}"


@pytest.mark.parametrize("command", ["mvsmamba-bench", "mvsmamba-profile", "mvsmamba-soak"])
def test_every_tool_that_composes_a_config_takes_override(command, capsys):
    text = help_text(TOOLS[command], capsys)
    assert "--override KEY=VALUE" in text and "repeatable" in text


def test_defaults_are_shown(capsys):
    text = help_text(bench.main, capsys)
    assert "(default: 512)" in text and "(default: none,dm_sdm)" in text
    assert "(default: 2000)" in help_text(soak.main, capsys)


def test_soak_takes_overrides_as_options(monkeypatch):
    seen = {}
    monkeypatch.setattr(memory_soak, "soak", lambda steps, every, overrides: seen.update(
        steps=steps, overrides=overrides) or {"samples": []})
    soak.main(["--steps", "3", "--override", "aggregation=none", "--override", "data.batch_size=1"])
    assert seen == {"steps": 3, "overrides": ["aggregation=none", "data.batch_size=1"]}
    with pytest.raises(SystemExit):
        soak.main(["aggregation=none"])  # positionals are not overrides any more


#: --help composes the config and prints it; what runs the task (torch, Lightning: 8 s of imports) is not needed
HELP_FREE_OF = ("torch", "lightning", "mvsmamba.training.fit", "mvsmamba.training.evaluate")


@pytest.mark.parametrize("script", ["train", "eval"])
def test_an_entry_points_help_lists_the_config_without_importing_the_task(script):
    entry = Path(__file__).resolve().parents[2] / "src" / f"{script}.py"
    code = ("import runpy, sys\nsys.argv = [sys.argv[1], '--help']\ntry:\n"
            "    runpy.run_path(sys.argv[0], run_name='__main__')\nexcept SystemExit:\n    pass\n"
            f"print('imported:', sorted(m for m in {HELP_FREE_OF!r} if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code, str(entry)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "== Configuration groups ==" in done.stdout and "max_steps: -1" in done.stdout
    assert done.stdout.rstrip().endswith("imported: []"), done.stdout[-300:]


@pytest.mark.parametrize("script, overrides", [("train", ["aggregation=none", "trainer.max_steps=5"]),
                                                 ("eval", ["data=tiny"])])
def test_an_entry_points_help_is_hydras_page_without_its_slow_listing(script, overrides):
    """The page the entry point prints for --help is, to the character, the one Hydra's own help prints."""
    entry = Path(__file__).resolve().parents[2] / "src" / f"{script}.py"
    hydras = ("import runpy, sys\nimport mvsmamba.training.help as fast\nsys.argv = sys.argv[1:]\n"
              "fast.print_help_if_asked = lambda *args: False  # Hydra's own --help\ntry:\n"
              "    runpy.run_path(sys.argv[0], run_name='__main__')\nexcept SystemExit:\n    pass\n")
    theirs = subprocess.run([sys.executable, "-c", hydras, str(entry), "--help", *overrides], capture_output=True,
                            text=True, timeout=120)
    ours = subprocess.run([sys.executable, str(entry), "--help", *overrides], capture_output=True, text=True,
                          timeout=120)
    assert theirs.returncode == 0 and ours.returncode == 0, theirs.stderr[-1000:] + ours.stderr[-1000:]
    assert "max_steps: 5" in ours.stdout or script == "eval"
    assert ours.stdout == theirs.stdout
