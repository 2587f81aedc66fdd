"""The README's Python snippet runs as printed after a clone, with the dataset its shell line
makes (here the fixture made by the same `uwdt generate`)."""
from __future__ import annotations

import re

from conftest import ROOT


def readme_blocks():
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python\n"):]
    section = section[: section.index("\n## ", 1)]
    return re.findall(r"```sh\n(.*?)```", section, re.S), re.findall(r"```python\n(.*?)```", section, re.S)


def test_the_readmes_python_snippet_runs(dataset_dir, monkeypatch, tmp_path):
    shell, python = readme_blocks()
    assert len(python) == 1 and len(shell) == 1
    # the shell block makes data/expert with the installed command; the fixture is that command's output
    assert "uwdt generate" in shell[0] and "--out data/expert" in shell[0]
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "expert").symlink_to(dataset_dir)
    (tmp_path / "docs").symlink_to(ROOT / "docs")
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(python[0], "README.md", "exec"), scope)
    assert len(scope["ds"]) > 0
    scope["envs"].close()
    scope["policy"].reset()
    action = scope["policy"].act(scope["obs"])  # the first decision of an episode takes no reward
    assert 0 <= int(action) < 5
