"""The build backend of `pip install .`: maturin's, with one guard in front.

uwdt's native module is compiled from this checkout's Rust source. Without a Rust toolchain
maturin would quietly download one (about 1 GB) into a temporary folder and build with it;
this backend stops first with a message saying what is missing and what to do. Set
`UWDT_ALLOW_RUST_DOWNLOAD=1` to let maturin download its temporary toolchain after all.
"""
from __future__ import annotations

import os
import shutil

import maturin
from maturin import *  # noqa: F401,F403 (every PEP 517 hook maturin defines)

MISSING_RUST = """
uwdt: no Rust toolchain (`cargo` is not on PATH).

The package's native module (the simulator, datasets and policies) is built from this
checkout's Rust source, which needs Rust 1.87 or newer:

    curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh    # https://rustup.rs
    . "$HOME/.cargo/env" && pip install .

or set UWDT_ALLOW_RUST_DOWNLOAD=1 to let maturin download a temporary toolchain (about
1 GB) for this one build. The build takes several minutes on 2 cores; `pip install -v .`
shows its progress.
"""


def _require_rust() -> None:
    if os.environ.get("UWDT_ALLOW_RUST_DOWNLOAD") or os.environ.get("MATURIN_NO_INSTALL_RUST"):
        return
    if shutil.which("cargo") is None:
        raise SystemExit(MISSING_RUST)


def _guarded(hook):
    def run(*args, **kwargs):
        _require_rust()
        return hook(*args, **kwargs)

    run.__name__ = hook.__name__
    run.__doc__ = hook.__doc__
    return run


# the hooks that compile (or ask for the toolchain); sdists need no Rust
for _name in (
    "build_wheel",
    "build_editable",
    "prepare_metadata_for_build_wheel",
    "prepare_metadata_for_build_editable",
    "get_requires_for_build_wheel",
    "get_requires_for_build_editable",
):
    if hasattr(maturin, _name):
        globals()[_name] = _guarded(getattr(maturin, _name))
