//! The QEMU image's file link (target only): request frames from a host file, reply frames to
//! a host file or, without one, as hex lines on the console, all over semihosting. The
//! serial modes bind [`Link`] to a UART instead ([`crate::uart`]).

use crate::semi::File;
use core::fmt::Write;
use sapo_core::controller::{Link, LinkError};

/// Where reply frames go.
#[derive(Debug)]
pub enum Sink {
    /// Binary frames appended to a file.
    File(File),
    /// One hex line per frame on the console.
    Hex(File),
}

/// Requests from a file, replies to a [`Sink`].
#[derive(Debug)]
pub struct SemiLink {
    input: File,
    output: Sink,
    /// Bytes read so far.
    pub read: usize,
    /// Frames written so far.
    pub written: usize,
}

impl SemiLink {
    /// A link reading `input` and writing to `output`.
    pub fn new(input: File, output: Sink) -> Self {
        SemiLink {
            input,
            output,
            read: 0,
            written: 0,
        }
    }
}

impl Link for SemiLink {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        match self.input.read(buf) {
            Ok(n) => {
                self.read += n;
                n
            }
            Err(_) => 0,
        }
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.written += 1;
        match &mut self.output {
            Sink::File(f) => f.write_all(bytes).map_err(|_| LinkError),
            Sink::Hex(f) => {
                let _ = f.write_str("reply-frame ");
                for b in bytes {
                    write!(f, "{b:02x}").map_err(|_| LinkError)?;
                }
                f.write_str("\n").map_err(|_| LinkError)
            }
        }
    }
}
