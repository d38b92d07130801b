//! # dreamflow-sim
//!
//! One simulator for training, evaluation and hardware-in-the-loop tests: a
//! deterministic 2.5-D world (a height grid with boxes, walls and pits), a
//! Go2-sized robot driven by body-velocity commands through a model of the
//! locomotion controller's tracking, footprint collisions that block motion
//! and are counted, and the robot's two height maps: the local one as the
//! LiDAR sees it (occluded cells unknown) and the privileged extended one.
//! Constants and definitions are in `docs/simulator.md`; where the crate
//! sits among the others, `docs/architecture.md`.
//!
//! Same seed, same bits: every random draw comes from a seeded SplitMix64.

pub mod batch;
pub mod episode;
pub mod follower;
pub mod grid_map;
pub mod lattice;
pub mod map_file;
pub mod occlusion;
pub mod planner;
pub mod robot;
pub mod scenario;
pub mod sensing;
pub mod terrain;
pub mod topview;
pub mod world;

pub use dreamflow_core::MapGeometry;
pub use robot::{Pose, Robot, TrackingModel};
pub use sensing::Sensor;
pub use world::World;

/// The simulator's earlier name of [`MapGeometry`] (the core's one map
/// geometry), kept so callers written against it still compile.
pub type MapSpec = MapGeometry;
