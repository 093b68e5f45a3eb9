//! Peripheral registers as the drivers see them: [`Regs`] (32-bit reads and writes at byte
//! offsets from a peripheral's base), [`Mmio`] (the volatile accesses on the target) and a
//! bounded wait on a status flag.
//!
//! Every driver of the crate (the UARTs, the watchdogs, the clock and reset-cause set-up) is
//! written against [`Regs`], so that its register sequence is unit-tested on the host with
//! the simulated register file of `regs::sim` (test builds only).

/// 32-bit registers of one peripheral, addressed by byte offset.
pub trait Regs {
    /// Reads the register at `offset`.
    fn read(&mut self, offset: usize) -> u32;
    /// Writes `value` to the register at `offset`.
    fn write(&mut self, offset: usize, value: u32);
    /// Read-modify-write: clears `clear`, then sets `set`.
    fn modify(&mut self, offset: usize, clear: u32, set: u32) {
        let v = self.read(offset);
        self.write(offset, (v & !clear) | set);
    }
}

/// Memory-mapped registers at a fixed base address (volatile accesses).
#[derive(Debug)]
pub struct Mmio {
    base: usize,
}

impl Mmio {
    /// The peripheral at `base`.
    ///
    /// # Safety
    /// `base` must be the address of a peripheral's register block on this chip, and nothing
    /// else may drive that peripheral while this value lives.
    pub const unsafe fn new(base: usize) -> Self {
        Mmio { base }
    }
}

impl Regs for Mmio {
    fn read(&mut self, offset: usize) -> u32 {
        // SAFETY: `new`'s contract: base + offset is a register of this peripheral.
        unsafe { core::ptr::read_volatile((self.base + offset) as *const u32) }
    }
    fn write(&mut self, offset: usize, value: u32) {
        // SAFETY: as for `read`.
        unsafe { core::ptr::write_volatile((self.base + offset) as *mut u32, value) }
    }
}

/// Polls `cond` until it holds, at most `limit` times; whether it held.
pub fn wait_for(mut cond: impl FnMut() -> bool, limit: u32) -> bool {
    for _ in 0..limit {
        if cond() {
            return true;
        }
    }
    false
}

/// The simulated register file of the unit tests.
#[cfg(test)]
pub(crate) mod sim {
    use super::Regs;
    use std::vec::Vec;

    /// Words of a simulated peripheral: 4 KiB, the size of an APB peripheral's window (the
    /// CMSDK watchdog's lock register is at 0xC00).
    pub const WORDS: usize = 1024;
    /// The register file a hook sees.
    pub type Mem = [u32; WORDS];

    /// A simulated register file: plain memory (a write to a `w1c` offset clears the bits
    /// written, as the CMSDK `STATE` register does), a log of writes, and a hook that plays
    /// the hardware (it may change registers after every access).
    #[allow(missing_debug_implementations)]
    pub struct Sim<F: FnMut(&mut Mem, Access)> {
        pub mem: Mem,
        pub writes: Vec<(usize, u32)>,
        pub reads: Vec<usize>,
        w1c: Option<usize>,
        hw: F,
    }

    /// One register access, as the hook sees it (after it took effect).
    #[derive(Clone, Copy, Debug, PartialEq)]
    pub enum Access {
        Read(usize),
        Write(usize, u32),
    }

    impl<F: FnMut(&mut Mem, Access)> Sim<F> {
        pub fn new(hw: F) -> Self {
            Sim {
                mem: [0; WORDS],
                writes: Vec::new(),
                reads: Vec::new(),
                w1c: None,
                hw,
            }
        }

        pub fn w1c(mut self, offset: usize) -> Self {
            self.w1c = Some(offset);
            self
        }
    }

    impl<F: FnMut(&mut Mem, Access)> Regs for &mut Sim<F> {
        fn read(&mut self, o: usize) -> u32 {
            let v = self.mem[o / 4];
            self.reads.push(o);
            (self.hw)(&mut self.mem, Access::Read(o));
            v
        }
        fn write(&mut self, o: usize, v: u32) {
            self.writes.push((o, v));
            if self.w1c == Some(o) {
                self.mem[o / 4] &= !v;
            } else {
                self.mem[o / 4] = v;
            }
            (self.hw)(&mut self.mem, Access::Write(o, v));
        }
    }
}
