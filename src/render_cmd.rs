//! `uwdt render`: one episode as a top-down GIF.

use crate::files;
use crate::options::{load_scenario, ScenarioOpts};
use crate::policies;
use anyhow::{bail, Result};
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;
use uwdt_sim::RoadNetwork;

#[derive(Args)]
pub struct RenderArgs {
    /// Scenario seed of the episode.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// idle | faster | slower | random | mcts | a training run folder
    #[arg(long, default_value = "faster")]
    policy: String,
    #[command(flatten)]
    mcts: policies::MctsOpts,
    #[command(flatten)]
    dt: policies::DtOpts,
    #[command(flatten)]
    scenario: ScenarioOpts,
    /// Output GIF.
    #[arg(long)]
    out: PathBuf,
    /// Pixels per metre.
    #[arg(long, default_value_t = 3.0)]
    scale: f64,
    /// Draw every simulation frame (15 fps) instead of one frame per decision (2 fps).
    #[arg(long)]
    every_frame: bool,
}

pub fn run(a: RenderArgs) -> Result<()> {
    let net = Arc::new(RoadNetwork::roundabout());
    let factory = policies::parse(&a.policy, &a.mcts, &a.dt)?;
    let scenario = load_scenario(&a.scenario.choice, &net)?;
    files::check_writable(&a.out)?;
    policies::inputs(&a.policy, files::Inputs::new())
        .file("--config", a.scenario.choice.config.as_deref())
        .check(&[("--out", &a.out)])?;
    if !(a.scale.is_finite() && a.scale > 0.5 && a.scale <= 20.0) {
        bail!(
            "--scale must be between 0.5 and 20 pixels per metre, got {}",
            a.scale
        );
    }
    let mut policy = factory.build();
    let gif = uwdt_render::render_episode(
        &scenario,
        &net,
        policy.as_mut(),
        a.seed,
        a.scenario.density,
        &uwdt_render::RenderOptions {
            scale: a.scale,
            every_frame: a.every_frame,
            title: format!("{} seed {}", factory.name(), a.seed),
        },
    )?;
    files::write_atomic(&a.out, &gif.bytes)?;
    eprintln!(
        "wrote {} ({} frames, {} steps, {})",
        a.out.display(),
        gif.frames,
        gif.steps,
        if gif.crashed {
            "crashed"
        } else if gif.arrived {
            "reached the exit"
        } else {
            "did not reach the exit"
        }
    );
    Ok(())
}
