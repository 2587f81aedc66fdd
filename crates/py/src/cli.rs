//! The `uwdt` command of the Python package: the same program as the `uwdt` binary (the root
//! crate's [`uwdt::run`]), called in-process by `uwdt._cli.main` (the console script that
//! `pip install .` writes into the environment's `bin/`).

use pyo3::prelude::*;
use std::ffi::OsString;

/// Runs the `uwdt` program with `argv` (the program name first) and returns its exit status.
/// The interpreter's lock is released for the run, so the command's own threads are free.
#[pyfunction]
pub fn cli_main(py: Python<'_>, argv: Vec<OsString>) -> u8 {
    py.detach(|| uwdt::run(argv))
}
