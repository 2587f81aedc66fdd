//! Policy names accepted on the command line.

use anyhow::{bail, Result};
use uwdt_eval::{PolicyFactory, ScriptedKind, ScriptedPolicy};

/// The policy a `--policy` argument names.
pub fn parse(name: &str) -> Result<Box<dyn PolicyFactory>> {
    match ScriptedKind::parse(name) {
        Some(k) => Ok(Box::new(ScriptedPolicy::new(k))),
        None => bail!("unknown policy {name:?}: expected one of idle, faster, slower, random"),
    }
}
