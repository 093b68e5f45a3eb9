//! The controller link: the frames (CRC-32 and COBS, one message per `0x00`-delimited frame:
//! [`frame`]) and the messages they carry ([`msg`]: the request and reply envelopes, each
//! request paired with its reply type).
//!
//! What the host and the controller must agree on byte for byte; the controller
//! ([`crate::controller`]) decodes and answers them, the host's client sends them.

pub mod frame;
pub mod msg;
pub mod schema;
