//! `uwdt scenario`: one sampled scenario's initial state as JSON (the golden-trace schema).

use crate::{files, load_scenario, ScenarioOpts};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;

#[derive(Args)]
pub struct ScenarioArgs {
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Output JSON file (default: stdout).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn run(a: ScenarioArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let config = load_scenario(&a.scenario, &net)?;
    let s = config.sample(&net, a.seed, a.scenario.density)?;
    let extra = match serde_json::to_value(&config)? {
        serde_json::Value::Object(m) => m,
        _ => unreachable!("config is a struct"),
    };
    let state = uwdt_sim::state::StateJson::from_world(&s.world, Some(a.seed), s.info, extra);
    let text = serde_json::to_string_pretty(&state)?;
    match &a.out {
        Some(p) => {
            files::check_writable(p)?;
            files::write_atomic(p, text.as_bytes())?;
            eprintln!("wrote {}", p.display());
        }
        None => outln!("{text}"),
    }
    Ok(())
}
