//! # uwdt-sim — the roundabout
//!
//! Owns everything up to and including one simulated step of the world: highway-env 1.12.1's
//! `roundabout-v0` road network ([`road`]), vehicle dynamics and controllers ([`vehicle`]),
//! collisions ([`collision`]), the environment's stepping order, reward and termination
//! ([`world`]), its observations ([`observation`]), the paper's traffic scenario
//! ([`scenario`]), the JSON world state ([`state`]) and the comparison of runs with traces
//! recorded from highway-env ([`trace`]).
//!
//! Knows nothing of policies, datasets or learning: those crates build on this one.

// `!(x <= tol)` on purpose throughout: a NaN must count as a failure, not a pass.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod collision;
pub mod incident;
pub mod math;
pub mod npy;
pub mod observation;
pub mod road;
pub mod scenario;
pub mod state;
pub mod trace;
pub mod vehicle;
pub mod world;

pub use observation::{GridConfig, KinematicsConfig, Observation, ObservationKind, OccupancyGrid};
pub use road::{LaneIndex, RoadNetwork};
pub use scenario::{Density, Scenario, ScenarioConfig, ScenarioName};
pub use vehicle::{MetaAction, Role, Vehicle};
pub use world::{EnvConfig, Info, SpeedReward, StepResult, World};
