//! A YARP peer in plain Rust: the parts of the YARP network protocol that
//! gazexr needs to talk to an iCub (name server, `tcp` and `mjpeg`
//! carriers, Bottles, images, envelopes, the controlboard's messages, the
//! frame transform server's thrift calls).
//!
//! Written from YARP's protocol documentation and observed behaviour of
//! YARP 3.5; no C++ is linked. Every length read off the wire is checked
//! against a bound (see [`Limits`]) before anything is allocated, and a
//! malformed message ends that one connection with an error that says why,
//! never the process.
//!
//! This module knows nothing of gazexr's controller, config or robot trait:
//! it has its own types, and `crate::robot::yarp` adapts them.

pub mod bottle;
pub mod camera;
pub mod controlboard;
pub mod envelope;
pub mod face;
pub mod frames;
pub mod image;
pub mod joypad;
pub mod mjpeg;
pub mod modes_record;
pub mod name;
pub mod output;
pub mod port;
pub mod wire;

use std::io;

/// Errors of the YARP layer.
#[derive(Debug, thiserror::Error)]
pub enum YarpError {
    /// The socket failed or the peer went away.
    #[error("i/o error talking to {peer}")]
    Io {
        peer: String,
        #[source]
        source: io::Error,
    },
    /// The peer sent bytes that break the protocol; the connection is dropped.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// A length off the wire is larger than we accept.
    #[error("{what} of {got} exceeds the limit of {limit}")]
    TooLarge {
        what: &'static str,
        got: u64,
        limit: u64,
    },
    /// An image whose header gives another size than the one expected (the
    /// camera model); refused before its pixels are decoded.
    #[error(
        "image {}x{} where the camera model says {}x{} (cameras.*.width_px/height_px \
         must describe the robot's cameras)",
        got.0, got.1, expected.0, expected.1
    )]
    WrongImageSize {
        got: (u32, u32),
        expected: (u32, u32),
    },
    /// A JPEG frame that does not decode; the frame is dropped.
    #[error("malformed message: JPEG does not decode")]
    Jpeg(#[source] ::image::ImageError),
    /// The name server does not know a port.
    #[error("port {0} is not registered with the name server")]
    NotRegistered(String),
    /// The name server could not be found or configured.
    #[error("name server: {0}")]
    NameServer(String),
    /// A remote device answered with a failure or something unexpected.
    #[error("{0}")]
    Remote(String),
}

impl YarpError {
    /// Whether this is one frame that is wrong (it does not decode, or is
    /// of another size), as opposed to a stream that is broken: the frame
    /// is dropped and the stream goes on.
    pub fn is_bad_frame(&self) -> bool {
        matches!(self, YarpError::Jpeg(_) | YarpError::WrongImageSize { .. })
    }

    pub(crate) fn io(peer: impl Into<String>, source: io::Error) -> Self {
        YarpError::Io {
            peer: peer.into(),
            source,
        }
    }

    pub(crate) fn malformed(msg: impl Into<String>) -> Self {
        YarpError::Malformed(msg.into())
    }
}

pub type Result<T> = std::result::Result<T, YarpError>;

pub use gazexr_sync::error_chain;

/// Bounds on what a peer may make us allocate or parse.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest message (all blocks of one YARP message together), bytes.
    pub max_message_bytes: usize,
    /// Most items in one Bottle list (at any depth).
    pub max_list_items: usize,
    /// Deepest nesting of Bottle lists.
    pub max_depth: usize,
    /// Largest image side, pixels.
    pub max_image_side_px: usize,
    /// Most blocks announced in one message index.
    pub max_blocks: usize,
    /// Most bytes of messages waiting in an input port's queue; the oldest
    /// go first (the newest message is always kept).
    pub max_queued_bytes: usize,
    /// The only image size taken (width, height), where it is known (a
    /// camera model): other sizes are refused from the image's header.
    pub image_px: Option<(u32, u32)>,
}

impl Limits {
    /// The limits for one camera's port whose images are `width` x
    /// `height`: a message no larger than such an image in the widest
    /// pixel format (with row padding and headers), `frames` of them
    /// waiting at most.
    pub fn for_camera(self, (width, height): (u32, u32), frames: usize) -> Limits {
        let (w, h) = (width as usize, height as usize);
        // 4 bytes a pixel (RGBA), up to 1023 bytes of row padding, and
        // room for the image header, the envelope and the wire's framing.
        let frame_bytes = w
            .saturating_mul(4)
            .saturating_add(1023)
            .saturating_mul(h)
            .saturating_add(16 << 10);
        Limits {
            max_message_bytes: frame_bytes.min(self.max_message_bytes),
            max_queued_bytes: frame_bytes.saturating_mul(frames),
            image_px: Some((width, height)),
            ..self
        }
    }

    /// An image of `got` pixels, if it is the size these limits take.
    pub fn check_image_size(&self, got: (u32, u32)) -> Result<()> {
        let max = self.max_image_side_px as u32;
        if got.0 == 0 || got.1 == 0 || got.0 > max || got.1 > max {
            return Err(YarpError::malformed(format!(
                "image size {}x{} outside 1..={max}",
                got.0, got.1
            )));
        }
        match self.image_px {
            Some(expected) if expected != got => Err(YarpError::WrongImageSize { got, expected }),
            _ => Ok(()),
        }
    }
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            // A 4096x4096 RGBA frame is 64 MiB; iCub's cameras are far smaller.
            max_message_bytes: 64 << 20,
            max_list_items: 1 << 20,
            max_depth: 32,
            max_image_side_px: 8192,
            max_blocks: 64,
            max_queued_bytes: 256 << 20,
            image_px: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_io_error_keeps_its_cause_as_source_and_prints_it_once() {
        let e = YarpError::io("/icub/head", io::Error::other("connection reset"));
        assert_eq!(e.to_string(), "i/o error talking to /icub/head");
        assert_eq!(
            error_chain(&e),
            "i/o error talking to /icub/head: connection reset"
        );
    }
}
