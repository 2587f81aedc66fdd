"""`pip install .`'s build backend (tools/pep517/uwdt_backend.py): maturin's hooks, but a
clear stop, not a silent 1 GB toolchain download, when Rust is missing."""
from __future__ import annotations

import importlib.util
import sys

import pytest

from conftest import ROOT

pytest.importorskip("maturin")


def load_backend():
    spec = importlib.util.spec_from_file_location("uwdt_backend", ROOT / "tools" / "pep517" / "uwdt_backend.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_without_cargo_the_build_stops_with_what_to_do(monkeypatch, tmp_path):
    backend = load_backend()
    monkeypatch.setenv("PATH", str(tmp_path))  # no cargo here
    monkeypatch.delenv("UWDT_ALLOW_RUST_DOWNLOAD", raising=False)
    monkeypatch.delenv("MATURIN_NO_INSTALL_RUST", raising=False)
    for hook in ("get_requires_for_build_wheel", "prepare_metadata_for_build_wheel", "build_wheel"):
        args = () if hook.startswith("get_requires") else (str(tmp_path),)
        with pytest.raises(SystemExit) as stop:
            getattr(backend, hook)(*args)
        assert "no Rust toolchain" in str(stop.value) and "rustup.rs" in str(stop.value), hook


def test_the_backend_is_maturins_where_rust_is_there_or_the_download_is_allowed(monkeypatch, tmp_path):
    backend = load_backend()
    import maturin

    assert backend.build_sdist is maturin.build_sdist
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.setenv("UWDT_ALLOW_RUST_DOWNLOAD", "1")
    # the guard steps aside; maturin then asks for its downloader, as it would without us
    assert "puccinialin" in backend.get_requires_for_build_wheel()


def test_pyproject_names_this_backend_and_the_command():
    if sys.version_info < (3, 11):
        pytest.skip("tomllib is Python 3.11+")
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["build-system"]["build-backend"] == "uwdt_backend"
    assert project["build-system"]["backend-path"] == ["tools/pep517"]
    assert project["project"]["scripts"]["uwdt"] == "uwdt._cli:main"
