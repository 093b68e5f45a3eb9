//! Where the stack is, and its peak use measured by painting: [`paint`] fills the free stack
//! below the live frames with a pattern, [`peak`] later finds the lowest word that was
//! overwritten.
//!
//! The image is linked with `flip-link` (`.cargo/config.toml`): the stack occupies the bottom
//! of SRAM, from `_sram_start` (`memory-*.x`) up to `_stack_start`, and the statics sit above
//! it, so an overflow faults below SRAM instead of writing them. [`layout`] tells the two
//! layouts apart (with `flip-link` the stack's top is the start of the statics' RAM region;
//! linked without it the top is the end of SRAM and the floor the statics' end) so that a
//! build without `flip-link` is measured correctly and reported as unprotected.

const PAINT: u32 = 0xA5A5_5A5A;
/// Words below the current stack pointer left alone while painting (this function's frame).
const GUARD_WORDS: usize = 64;

extern "C" {
    static mut _stack_start: u32;
    static mut _stack_end: u32;
    static mut _ram_start: u32;
    static mut _sram_start: u32;
}

/// The stack's place in SRAM.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// Lowest stack address.
    pub floor: usize,
    /// The initial stack pointer (the stack grows down from here).
    pub top: usize,
    /// Whether the stack is below the statics (`flip-link`): an overflow faults.
    pub below_statics: bool,
}

impl Layout {
    /// Bytes of stack.
    pub fn size(&self) -> usize {
        self.top - self.floor
    }
}

/// The stack's place in SRAM, from the linker's symbols.
pub fn layout() -> Layout {
    // Only the addresses of the linker symbols are taken (no access).
    let top = core::ptr::addr_of_mut!(_stack_start) as usize;
    let ram = core::ptr::addr_of_mut!(_ram_start) as usize;
    if top <= ram {
        Layout {
            floor: core::ptr::addr_of_mut!(_sram_start) as usize,
            top,
            below_statics: true,
        }
    } else {
        Layout {
            floor: core::ptr::addr_of_mut!(_stack_end) as usize,
            top,
            below_statics: false,
        }
    }
}

/// Paints the unused stack region.
pub fn paint() {
    let lo = layout().floor;
    let sp = cortex_m::register::msp::read() as usize;
    let end = sp.saturating_sub(4 * GUARD_WORDS);
    let mut p = lo;
    while p + 4 <= end {
        // SAFETY: the words between the stack's floor and below the live stack belong to no
        // Rust object; volatile so the stores are not elided.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack used at the deepest point since [`paint`], and the bytes available.
pub fn peak() -> (usize, usize) {
    let l = layout();
    let mut p = l.floor;
    // SAFETY: reads of words in the painted region (see `paint`).
    while p < l.top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    (l.top - p, l.size())
}
