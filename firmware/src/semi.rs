//! Host I/O over Arm semihosting (target only) (QEMU `-semihosting-config enable=on,target=native`): the
//! command line, binary files, the console and the exit status.
//!
//! Every call is a `BKPT 0xAB` trap that the debugger or QEMU services; without one attached
//! the core halts. That is why only the QEMU/bench image uses this module: a production board
//! binds the controller's `Link` to a UART instead.

use core::fmt;
use cortex_m_semihosting::{debug, nr, syscall, syscall1};

/// A semihosting call failed (the host returned -1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SemiError;

/// `SYS_GET_CMDLINE`: the command line (`arg=` values joined by spaces) into `buf`.
pub fn cmdline(buf: &mut [u8]) -> Result<&str, SemiError> {
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    // SAFETY: the host writes the command line into buf (live, writable, of the stated length)
    // and its length into block[1]; both outlive the call.
    let r = unsafe { syscall1(nr::GET_CMDLINE, block.as_mut_ptr() as usize) };
    if r != 0 {
        return Err(SemiError);
    }
    let len = block[1].min(buf.len());
    core::str::from_utf8(&buf[..len]).map_err(|_| SemiError)
}

/// An open host file.
#[derive(Debug)]
pub struct File(usize);

impl File {
    fn open(path: &str, mode: usize) -> Result<File, SemiError> {
        // SYS_OPEN wants a NUL-terminated name.
        let mut name = [0u8; 256];
        if path.len() >= name.len() {
            return Err(SemiError);
        }
        name[..path.len()].copy_from_slice(path.as_bytes());
        // SAFETY: name is NUL-terminated and outlives the call; the length excludes the NUL.
        let fd = unsafe { syscall!(OPEN, name.as_ptr(), mode, path.len()) };
        if fd == usize::MAX {
            Err(SemiError)
        } else {
            Ok(File(fd))
        }
    }

    /// Opens for reading (binary).
    pub fn open_read(path: &str) -> Result<File, SemiError> {
        Self::open(path, nr::open::R_BINARY)
    }

    /// Creates or truncates for writing (binary).
    pub fn create(path: &str) -> Result<File, SemiError> {
        Self::open(path, nr::open::W_TRUNC_BINARY)
    }

    /// The console (`:tt` in write mode is the host's stdout).
    pub fn stdout() -> Result<File, SemiError> {
        Self::open(":tt", nr::open::W_TRUNC)
    }

    /// `SYS_READ`: reads up to `buf.len()` bytes; returns how many were read (0 at the end).
    pub fn read(&mut self, buf: &mut [u8]) -> Result<usize, SemiError> {
        // SAFETY: buf is live and writable for its length.
        let not_read = unsafe { syscall!(READ, self.0, buf.as_mut_ptr(), buf.len()) };
        if not_read > buf.len() {
            return Err(SemiError);
        }
        Ok(buf.len() - not_read)
    }

    /// `SYS_WRITE`: writes all of `bytes` (the host reports how many it did not write).
    pub fn write_all(&mut self, bytes: &[u8]) -> Result<(), SemiError> {
        if bytes.is_empty() {
            return Ok(());
        }
        // SAFETY: bytes is live for its length.
        let not_written = unsafe { syscall!(WRITE, self.0, bytes.as_ptr(), bytes.len()) };
        if not_written == 0 {
            Ok(())
        } else {
            Err(SemiError)
        }
    }
}

impl Drop for File {
    fn drop(&mut self) {
        // SAFETY: closes a handle this File owns.
        unsafe {
            syscall!(CLOSE, self.0);
        }
    }
}

impl fmt::Write for File {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        self.write_all(s.as_bytes()).map_err(|_| fmt::Error)
    }
}

/// Ends the QEMU run: exit status 0 on success, 1 on failure.
pub fn exit(success: bool) -> ! {
    debug::exit(if success {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    // Only reached without a host to stop us.
    loop {
        cortex_m::asm::bkpt();
    }
}
