//! Peak stack measurement by painting: fill the free RAM between the end of the statics
//! (`_stack_end` of cortex-m-rt's `link.x`) and the current stack pointer with a pattern,
//! and later find the lowest word that was overwritten.

const PAINT: u32 = 0xA5A5_5A5A;
/// Words below the current stack pointer left alone while painting (this function's frame).
const GUARD_WORDS: usize = 64;

extern "C" {
    static mut _stack_end: u32;
    static mut _stack_start: u32;
}

fn bounds() -> (*mut u32, *mut u32) {
    // Only the addresses of the linker symbols are taken (no access).
    (
        core::ptr::addr_of_mut!(_stack_end),
        core::ptr::addr_of_mut!(_stack_start),
    )
}

/// Paints the unused stack region.
pub fn paint() {
    let (lo, _) = bounds();
    let sp = cortex_m::register::msp::read() as usize;
    let end = sp.saturating_sub(4 * GUARD_WORDS);
    let mut p = lo as usize;
    while p + 4 <= end {
        // SAFETY: the words between the end of the statics and below the live stack belong to
        // no Rust object; volatile so the stores are not elided.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack used at the deepest point since [`paint`], and the bytes available.
pub fn peak() -> (usize, usize) {
    let (lo, hi) = bounds();
    let mut p = lo as usize;
    let top = hi as usize;
    // SAFETY: reads of words in the painted region (see `paint`).
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    (top - p, top - lo as usize)
}
