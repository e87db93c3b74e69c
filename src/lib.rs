//! gazexr: move a humanoid robot's eyes by looking, inside a VR headset.
//!
//! See `DESIGN.md` (shared with the project) for frames, signs and equations.

pub mod core;
pub mod config;
pub mod robot;
pub mod trace;
pub mod gaze;
pub mod scenario;
pub mod control_loop;
pub mod sim;
pub mod plot;
pub mod replay;
pub mod compositor;
pub mod gpu;
pub mod simcam;
pub mod snapshot;
pub mod yarp;
