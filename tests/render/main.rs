//! The compositor and the simulated cameras on a GPU (Mesa's software
//! Vulkan in CI): quads where eq. 2 puts them, the gaze pixel, world lock,
//! reference snapshots and `gazexr snapshot` end to end. Without an adapter
//! they skip, except under CI (env `CI` set) where they fail.

mod support;

mod compositor_gaze;
mod compositor_quads;
mod compositor_reference;
mod compositor_snapshot_cli;
mod compositor_world;
