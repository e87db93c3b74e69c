//! The math core's tests, against independent computation: eq. 1 both ways
//! (kinematics), eqs. 2-3 and the focal relation (geometry), the dead zone,
//! the velocity law and saturation (controller), the encoder history, the
//! video's fovea and its warp.
//!
//! They link the core alone (no app, GPU, XR or window crates); `support`
//! builds the iCub3 parameters from the core's own types.

mod support;

mod avatar;
mod combined;
mod controller;
mod deadzone;
mod face;
mod fovea;
mod geometry;
mod history;
mod kinematics;
mod neck;
