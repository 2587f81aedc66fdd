"""The `uwdt` command that the package installs (`[project.scripts]`): the same program as the
binary cargo builds, in this environment's `bin/`."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import run_uwdt


def installed_uwdt() -> Path:
    exe = Path(sys.executable).parent / "uwdt"
    if not exe.exists():
        found = shutil.which("uwdt")
        if found is None:
            pytest.fail("the package's `uwdt` command is not installed beside this Python")
        exe = Path(found)
    return exe


def test_the_installed_command_is_the_same_program_as_the_binary(tmp_path):
    exe = installed_uwdt()
    for args in (["--version"], ["config", "--scenario", "tight"], ["scenario", "--seed", "7", "--density", "high"]):
        mine = subprocess.run([str(exe), *args], capture_output=True, text=True)
        assert mine.returncode == 0, mine.stderr
        assert mine.stdout == run_uwdt(*args).stdout, args


def test_the_installed_command_writes_files_and_keeps_the_binarys_exit_codes(tmp_path):
    exe = installed_uwdt()
    out = tmp_path / "world.json"
    p = subprocess.run([str(exe), "scenario", "--seed", "3", "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    theirs = tmp_path / "binary.json"
    run_uwdt("scenario", "--seed", "3", "--out", str(theirs))
    assert out.read_bytes() == theirs.read_bytes()
    bad = subprocess.run([str(exe), "config", "--scenario", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown scenario" in bad.stderr
    # python -m uwdt is the same command
    m = subprocess.run([sys.executable, "-m", "uwdt", "--version"], capture_output=True, text=True)
    assert m.returncode == 0 and m.stdout == run_uwdt("--version").stdout
