//! The road: lane geometry and the network of lanes (highway-env's `road/`).

pub mod lane;
pub mod network;

pub use lane::{Geometry, Lane, LineType};
pub use network::{LaneIndex, NodeId, Road, RoadId, RoadNetwork, RouteLane};
