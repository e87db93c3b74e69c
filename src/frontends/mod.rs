//! The front-ends: each runs the one control loop with its own ends.
//!
//! `sim`, `replay`, `snapshot`, `bench` and `plot` run headless; `robot_end`
//! is `gazexr robot`, the controller next to the robot; `headset` and
//! `preview` are the operator's two viewers.

pub mod bench;
pub mod headset;
pub(crate) mod overlay_layers;
pub mod plot;
pub mod preview;
pub mod replay;
pub mod robot_end;
pub mod sim;
pub mod snapshot;
pub(crate) mod viewer;
