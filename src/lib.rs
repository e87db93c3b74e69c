//! gazexr, the application: move a humanoid robot's eyes by looking, inside
//! a VR headset. The layers below it are crates of their own:
//! `gazexr-core` (the math), `gazexr-yarp` (the robot's middleware),
//! `gazexr-render` (the GPU side), `gazexr-xr` (OpenXR), `gazexr-video`
//! (the long link's video), `gazexr-sync`
//! (hand-offs between threads). This crate is the glue and the ends: the
//! config, the robots, the gaze sources, the one control loop, the trace and
//! the front-ends the `gazexr` binary runs. See `docs/design.md`.

pub mod avatar;
pub mod config;
pub mod control;
pub mod face;
mod failing;
pub mod frontends;
pub mod gaze;
pub mod lab;
pub mod overlays;
pub mod robot;
pub mod trace;
pub mod video;
