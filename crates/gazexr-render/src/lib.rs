//! gazexr's GPU side: a wgpu context ([`gpu`]), the compositor that draws
//! quad layers into views the way an OpenXR runtime does ([`compositor`]),
//! the simulated eye cameras ([`sim_cameras`]) and the HUD ([`hud`]).
//!
//! It knows views, layers and textures. It must not know robots, gaze
//! sources or the application's config: what to draw comes in as its own
//! types (`HeadsetOptics`, `QuadLayer`, `Space`) and the core's geometry.

pub mod compositor;
mod glyphs;
pub mod gpu;
pub mod hud;
pub mod sim_cameras;
