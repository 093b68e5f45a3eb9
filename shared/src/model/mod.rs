//! The artefacts the host bakes into the controller image: the weight blob (`SAPQ`) and the
//! surrogate blob (`SAPU`) with their fingerprints ([`blob`]: formats, in-place parsing), and
//! the post-training quantisation that turns an f32 network into the weight blob's payload
//! ([`quantise`]).
//!
//! Above the network ([`crate::net`], whose int8 view a parsed blob borrows) and the plant;
//! beside the link ([`crate::wire`]), which carries requests, not models. Both share the CRCs
//! of [`crate::crc`].

pub mod blob;
pub mod quantise;
