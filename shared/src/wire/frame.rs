//! Framing for the controller link: a CRC-32 trailer and COBS byte stuffing, one message per
//! `0x00`-delimited frame.
//!
//! ```text
//!   frame = COBS( payload || crc32(payload) as 4 bytes little-endian ) || 0x00
//! ```
//!
//! - **COBS** (Cheshire & Baker 1999): the encoded bytes contain no `0x00`, so a zero always
//!   ends a frame and a receiver resynchronises after any corruption at the next zero. Overhead
//!   is one byte per 254 bytes plus one. The encoder emits the canonical form (no empty group
//!   after a final 254-byte run, as in the examples of the COBS paper); the decoder accepts both.
//! - **CRC-32/IEEE** ([`crate::crc`]) over the payload catches what COBS cannot (flipped bits,
//!   lost bytes inside a frame).
//! - **Payload**: a postcard message ([`crate::wire::msg`]); [`decode_msg`] also rejects bytes left
//!   over after the message.
//!
//! Decoding is done in place (COBS never grows data), so a receiver needs one buffer of
//! [`max_frame_len`]`(max payload)` bytes and nothing else. [`FrameAccumulator`] collects a
//! byte stream into frames; an oversize frame is dropped up to its delimiter and reported once.
//!
//! ```
//! use sapo_core::wire::frame::{decode_frame, encode_frame};
//! let mut out = [0u8; 32];
//! let len = encode_frame(&[0x11, 0x00, 0x22], &mut out).unwrap();
//! assert_eq!(out[len - 1], 0); // the delimiter
//! assert!(!out[..len - 1].contains(&0));
//! let payload = decode_frame(&mut out[..len - 1]).unwrap();
//! assert_eq!(payload, &[0x11, 0x00, 0x22]);
//! ```

use crate::crc::{crc32, Crc32};
use core::fmt;
use serde::{Deserialize, Serialize};

/// Bytes of the CRC trailer.
pub const CRC_LEN: usize = 4;

/// Largest COBS encoding of `len` bytes (without the delimiter).
pub const fn cobs_max_len(len: usize) -> usize {
    len + len / 254 + 1
}

/// Largest frame (including the delimiter) for a payload of at most `payload_max` bytes.
pub const fn max_frame_len(payload_max: usize) -> usize {
    cobs_max_len(payload_max + CRC_LEN) + 1
}

/// Why a frame was rejected (or could not be built).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FrameError {
    /// The frame is longer than the receive buffer (its bytes were dropped).
    Oversize,
    /// A `0x00` inside the encoded bytes (a delimiter in the wrong place).
    ZeroByte(usize),
    /// A COBS code points past the end of the frame (truncated frame).
    Truncated,
    /// Fewer decoded bytes than the CRC trailer.
    TooShort(usize),
    /// The CRC trailer does not match (received, computed).
    BadCrc(u32, u32),
    /// The payload is not a valid encoding of the expected message.
    Decode,
    /// Bytes left over after the message.
    Trailing(usize),
    /// The output buffer cannot hold the encoded frame (bytes needed).
    BufferTooSmall(usize),
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            FrameError::Oversize => write!(f, "frame: longer than the receive buffer"),
            FrameError::ZeroByte(i) => write!(f, "frame: zero byte at offset {i} inside the frame"),
            FrameError::Truncated => write!(f, "frame: truncated (COBS group runs past the end)"),
            FrameError::TooShort(n) => write!(f, "frame: {n} decoded bytes, fewer than the CRC"),
            FrameError::BadCrc(r, c) => {
                write!(f, "frame: CRC {r:#010x} received, {c:#010x} computed")
            }
            FrameError::Decode => write!(f, "frame: payload does not decode"),
            FrameError::Trailing(n) => write!(f, "frame: {n} bytes after the message"),
            FrameError::BufferTooSmall(n) => {
                write!(f, "frame: output buffer too small ({n} bytes needed)")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for FrameError {}

/// COBS-encodes `bytes` into `out` (no delimiter); returns the encoded length.
pub fn cobs_encode<I: IntoIterator<Item = u8>>(
    bytes: I,
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let cap = out.len();
    if cap == 0 {
        return Err(FrameError::BufferTooSmall(1));
    }
    let mut code_idx = 0usize;
    let mut code = 1u8;
    let mut w = 1usize;
    let mut closed_full = false;
    for b in bytes {
        closed_full = false;
        if b == 0 {
            out[code_idx] = code;
            code_idx = w;
            w += 1;
            code = 1;
        } else {
            if w >= cap {
                return Err(FrameError::BufferTooSmall(w + 1));
            }
            out[w] = b;
            w += 1;
            code += 1;
            if code == 0xFF {
                out[code_idx] = code;
                code_idx = w;
                w += 1;
                code = 1;
                closed_full = true;
            }
        }
        if code_idx >= cap {
            return Err(FrameError::BufferTooSmall(code_idx + 1));
        }
    }
    if closed_full {
        // A final full run needs no empty group after it.
        return Ok(w - 1);
    }
    out[code_idx] = code;
    Ok(w)
}

/// Decodes COBS in place (no delimiter in `buf`); returns the decoded length.
pub fn cobs_decode_in_place(buf: &mut [u8]) -> Result<usize, FrameError> {
    let len = buf.len();
    let (mut r, mut w) = (0usize, 0usize);
    while r < len {
        let code = buf[r];
        if code == 0 {
            return Err(FrameError::ZeroByte(r));
        }
        r += 1;
        for _ in 1..code {
            if r >= len {
                return Err(FrameError::Truncated);
            }
            let b = buf[r];
            if b == 0 {
                return Err(FrameError::ZeroByte(r));
            }
            buf[w] = b;
            w += 1;
            r += 1;
        }
        if code != 0xFF && r < len {
            buf[w] = 0;
            w += 1;
        }
    }
    Ok(w)
}

/// Builds a frame (`COBS(payload || crc) || 0x00`) into `out`; returns its length.
pub fn encode_frame(payload: &[u8], out: &mut [u8]) -> Result<usize, FrameError> {
    let crc = crc32(payload).to_le_bytes();
    let need = max_frame_len(payload.len());
    let n = cobs_encode(payload.iter().copied().chain(crc), out)
        .map_err(|_| FrameError::BufferTooSmall(need))?;
    if n >= out.len() {
        return Err(FrameError::BufferTooSmall(n + 1));
    }
    out[n] = 0;
    Ok(n + 1)
}

/// Decodes one frame in place (`frame` = the bytes before the delimiter; a single trailing
/// `0x00` is tolerated) and checks the CRC; returns the payload.
pub fn decode_frame(frame: &mut [u8]) -> Result<&[u8], FrameError> {
    let end = if frame.last() == Some(&0) {
        frame.len() - 1
    } else {
        frame.len()
    };
    let body = &mut frame[..end];
    let n = cobs_decode_in_place(body)?;
    if n < CRC_LEN {
        return Err(FrameError::TooShort(n));
    }
    let (payload, crc) = body[..n].split_at(n - CRC_LEN);
    let got = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    let mut c = Crc32::new();
    c.update(payload);
    let want = c.finish();
    if got != want {
        return Err(FrameError::BadCrc(got, want));
    }
    Ok(payload)
}

/// Serialises `msg` with postcard into `scratch` and frames it into `out`; returns the frame
/// length. `scratch` needs the message's `POSTCARD_MAX_SIZE`, `out` [`max_frame_len`] of it.
pub fn encode_msg<T: Serialize>(
    msg: &T,
    scratch: &mut [u8],
    out: &mut [u8],
) -> Result<usize, FrameError> {
    let cap = scratch.len();
    let payload =
        postcard::to_slice(msg, scratch).map_err(|_| FrameError::BufferTooSmall(cap + 1))?;
    encode_frame(payload, out)
}

/// Decodes a frame in place and deserialises the message it carries.
pub fn decode_msg<'a, T: Deserialize<'a>>(frame: &'a mut [u8]) -> Result<T, FrameError> {
    let payload = decode_frame(frame)?;
    let (msg, rest) = postcard::take_from_bytes::<T>(payload).map_err(|_| FrameError::Decode)?;
    if !rest.is_empty() {
        return Err(FrameError::Trailing(rest.len()));
    }
    Ok(msg)
}

/// Collects a byte stream into frames in a fixed buffer of `N` bytes.
#[derive(Clone, Debug)]
pub struct FrameAccumulator<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflow: bool,
}

impl<const N: usize> Default for FrameAccumulator<N> {
    fn default() -> Self {
        Self::new()
    }
}

/// What [`FrameAccumulator::feed`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Feed<'a> {
    /// All bytes consumed, no frame complete yet.
    Pending,
    /// A complete frame (COBS-encoded, delimiter removed) after consuming `consumed` bytes;
    /// pass it to [`decode_frame`] / [`decode_msg`].
    Frame {
        /// Input bytes consumed, including the delimiter.
        consumed: usize,
        /// The frame's bytes.
        frame: &'a mut [u8],
    },
    /// A frame longer than the buffer ended after `consumed` bytes; it was dropped.
    Oversize {
        /// Input bytes consumed, including the delimiter.
        consumed: usize,
    },
}

impl<const N: usize> FrameAccumulator<N> {
    /// An empty accumulator.
    pub const fn new() -> Self {
        FrameAccumulator {
            buf: [0; N],
            len: 0,
            overflow: false,
        }
    }

    /// Feeds bytes until a frame completes (empty frames, i.e. repeated delimiters, are
    /// skipped). Call again with the rest of the input after a `Frame` or `Oversize`.
    pub fn feed<'a>(&'a mut self, bytes: &[u8]) -> Feed<'a> {
        for (i, &b) in bytes.iter().enumerate() {
            if b == 0 {
                let (len, over) = (self.len, self.overflow);
                self.len = 0;
                self.overflow = false;
                if over {
                    return Feed::Oversize { consumed: i + 1 };
                }
                if len > 0 {
                    return Feed::Frame {
                        consumed: i + 1,
                        frame: &mut self.buf[..len],
                    };
                }
            } else if self.len < N {
                self.buf[self.len] = b;
                self.len += 1;
            } else {
                self.overflow = true;
            }
        }
        Feed::Pending
    }

    /// Bytes of the frame in progress.
    pub fn pending(&self) -> usize {
        self.len
    }
}
