//! Helpers shared by the benches.
//!
//! [`transport`]: the peer process of the transport bench and the protocol
//! both sides speak.

pub mod transport;
