//! The long link's camera video (DESIGN §11): `gazexr robot` codes each
//! camera next to the robot and sends it to the viewer as datagrams that a
//! lost packet does not stall; the viewer decodes it and shows it through
//! the same compositor path as the YARP images.
//!
//! - [`codec`]: H.264 (OpenH264) encoder and decoder, low-latency settings.
//! - [`foveation`]: the gaze warp on images (robot side; the viewer's
//!   reference unwarp).
//! - [`mjpeg`]: the baseline, JPEG per frame as YARP's `mjpeg` carrier.
//! - [`bench`]: `gazexr bench video`'s figures.

pub mod bench;
pub mod codec;
pub mod foveation;
pub mod mjpeg;
