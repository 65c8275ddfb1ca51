"""The console entry points: --help prints the page without importing the task (torch, Lightning)."""
import subprocess
import sys


def test_the_train_entry_points_help_prints_the_page_without_torch():
    code = ("from mvsmamba.training.entry_points import train_main; import sys; "
            "sys.argv = ['mvsmamba-train', '--help']; train_main(); "
            "print('torch imported:', 'torch' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "== Configuration groups ==" in done.stdout and "task_name: train" in done.stdout
    assert done.stdout.rstrip().endswith("torch imported: False"), done.stdout[-300:]


def test_a_missing_config_folder_is_one_line(monkeypatch, capsys, tmp_path):
    import pytest

    from mvsmamba.training import entry_points

    monkeypatch.setattr(entry_points, "CONF_DIR", tmp_path / "conf")
    monkeypatch.setattr(sys, "argv", ["mvsmamba-eval", "ckpt_path=null"])
    with pytest.raises(SystemExit) as stop:
        entry_points.eval_main()
    assert str(stop.value.code).startswith("error: no eval.yaml in ") and "\n" not in str(stop.value.code)
