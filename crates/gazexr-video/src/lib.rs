//! The long link's camera video (DESIGN §11): `gazexr robot` codes each
//! camera next to the robot and sends it to the viewer as datagrams that a
//! lost packet does not stall; the viewer decodes it and shows it through
//! the same compositor path as the YARP images.

pub mod clock;
pub mod proxy;
pub mod seal;
pub mod transport;
pub mod wire;
