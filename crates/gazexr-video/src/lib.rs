//! The long link's camera video (DESIGN §11): `gazexr robot` codes each
//! camera next to the robot and sends it to the viewer as datagrams that a
//! lost packet does not stall; the viewer decodes it and shows it through
//! the same compositor path as the YARP images.
//!
//! The link, bottom up:
//! - [`seal`]: every datagram authenticated and encrypted (ChaCha20-
//!   Poly1305, keys from the gaze key), with a replay window;
//! - [`wire`]: a coded frame and its metadata cut into datagram bodies,
//!   the viewer's control messages, and the [`wire::Reassembler`] where
//!   the newest frame wins and a loss waits for a keyframe;
//! - [`transport`]: [`transport::VideoSender`] and
//!   [`transport::VideoReceiver`] over UDP, one thread each;
//! - [`proxy`]: a UDP impairment proxy (delay, jitter, loss, a bandwidth
//!   cap) for the tests and the bench.
//!
//! The link knows nothing of the codec: to it a frame is bytes and metadata.
//! The pictures:
//! - [`codec`]: H.264 (OpenH264) encoder and decoder, low-latency settings.
//! - [`foveation`]: the gaze warp on images (robot side; the viewer's
//!   reference unwarp).
//! - [`mjpeg`]: the baseline, JPEG per frame as YARP's `mjpeg` carrier.
//! - [`bench`]: `gazexr bench video`'s figures.

pub mod bench;
pub mod codec;
pub mod foveation;
pub mod mjpeg;
pub mod proxy;
pub mod seal;
pub mod transport;
pub mod wire;
