"""Keeping freed memory in the process: large tensors stop page-faulting once their memory has been used before;
nothing changes off glibc; the entry points follow the config key."""
import platform
import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from mvsmamba.training import errors
from mvsmamba.utils import host_memory

ON_GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# 30 rounds of a 64 MB tensor written and freed; prints the minor page faults of each round
ROUNDS = """
import resource, sys, torch
from mvsmamba.utils.host_memory import retain_freed_memory
applied = retain_freed_memory() if sys.argv[1] == "retain" else False
faults = []
for _ in range(30):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.empty(16 * 1024 * 1024).fill_(1.0)
    del x
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(applied, *faults)
"""
PAGES = 64 * 1024 * 1024 // 4096


def rounds(mode: str) -> tuple[bool, list[int]]:
    # a fresh process: the setting is process-wide and would outlive the test
    out = subprocess.run([sys.executable, "-c", ROUNDS, mode], capture_output=True, text=True, check=True).stdout
    applied, *faults = out.split()
    return applied == "True", [int(f) for f in faults]


@pytest.mark.skipif(not ON_GLIBC, reason="glibc's malloc only")
def test_freed_tensors_are_reused_without_new_page_faults():
    applied, default = rounds("default")
    assert not applied
    # glibc's default maps the 64 MB afresh every round: one fault per page, each time
    assert all(f >= 0.9 * PAGES for f in default[-10:]), default
    applied, kept = rounds("retain")
    assert applied
    # kept: the first rounds still grow the heap (glibc's bins settle after a few frees), then none faults
    assert sum(kept[-10:]) < 0.05 * PAGES, kept


def test_off_glibc_nothing_changes(monkeypatch):
    monkeypatch.setattr(platform, "system", lambda: "Darwin")
    assert host_memory.retain_freed_memory() is False
    monkeypatch.setattr(platform, "system", lambda: "Linux")
    monkeypatch.setattr(platform, "libc_ver", lambda *a, **k: ("musl", "1.2"))
    assert host_memory.retain_freed_memory() is False


@pytest.mark.parametrize("setting", [True, False, None])
def test_the_entry_points_follow_the_config_key(monkeypatch, setting):
    calls = []
    monkeypatch.setattr(host_memory, "retain_freed_memory", lambda: calls.append(1) or True)
    cfg = OmegaConf.create({} if setting is None else {"retain_freed_memory": setting})
    assert errors.run(lambda c: "done", cfg) == "done"
    assert calls == ([1] if setting else [])


@pytest.mark.parametrize("name, kept", [("train", False), ("eval", True)])
def test_eval_keeps_freed_memory_by_default_and_training_does_not(name, kept):
    from pathlib import Path
    config = OmegaConf.load(Path(__file__).resolve().parents[2] / "conf" / f"{name}.yaml")
    assert config.retain_freed_memory is kept


def test_the_bench_and_profile_follow_the_entry_points():
    from mvsmamba.tools import profile
    assert profile.retains_freed_memory("inference") is True and profile.retains_freed_memory("training") is False
