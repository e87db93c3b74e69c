//! gazexr: move a humanoid robot's eyes by looking, inside a VR headset.
//!
//! See `DESIGN.md` (shared with the project) for frames, signs and equations.

pub mod bench;
pub mod compositor;
pub mod config;
pub mod control_loop;
pub mod core;
pub mod gaze;
pub mod gaze_link;
pub mod gpu;
pub mod headset;
pub mod hud;
pub mod plot;
pub mod preview;
pub mod realtime;
pub mod replay;
pub mod robot;
pub mod robot_end;
pub mod scenario;
pub mod sim;
pub mod simcam;
pub mod snapshot;
pub mod trace;
pub mod xr;
pub mod yarp;
