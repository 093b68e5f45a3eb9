//! Instruction (cycle) counting with SysTick (target only).
//!
//! SysTick runs from the core clock as a 24-bit down-counter; its wrap exception extends it to
//! 64 bits. On an STM32F407 one tick is one CPU cycle. Under QEMU's `mps2-an386` the SysTick
//! core clock is the board's 25 MHz, and with `-icount shift=0` virtual time advances exactly
//! 1 ns per guest instruction, so one tick is 40 instructions; [`Counter::calibrate`] measures
//! that ratio with a loop of known length instead of trusting it. The [`Clock`] the controller
//! sees returns *instructions* (QEMU) or *cycles* (hardware) at a nominal 168 ticks per us, so
//! `ticks / 168e6` is the time on a 168 MHz core at one instruction per cycle.

use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{SCB, SYST};
use sapo_core::clock::Clock;

const RELOAD: u32 = 0x00FF_FFFF;
static WRAPS: AtomicU32 = AtomicU32::new(0);
/// Instructions per tick as last calibrated (the unit of `sapo_core::profile`'s ticks).
static PER_TICK: AtomicU32 = AtomicU32::new(1);

/// Instructions (cycles) per SysTick tick as last calibrated ([`Counter::calibrate`]).
pub fn per_tick() -> u64 {
    PER_TICK.load(Ordering::Relaxed) as u64
}

/// The SysTick exception's work: counts a wrap. Each image's `SysTick` handler calls it (the
/// handler is defined in the binary, where the linker is sure to keep it).
pub fn on_systick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// Raw SysTick ticks since [`Counter::start`] (also from an exception handler).
///
/// Read with interrupts masked, so the wrap count cannot change under us. The exception
/// fires when the counter reaches 0; if it is pending but has not run, the wrap is counted
/// here when `cur` is already in the new period (0, or just reloaded near `RELOAD`), and
/// not when the counter reached 0 only after `cur` was read (then `cur` is small). A
/// reading of 0 belongs to the new period, which keeps the count monotonic.
pub fn raw_ticks() -> u64 {
    cortex_m::interrupt::free(|_| {
        let mut wraps = WRAPS.load(Ordering::Relaxed) as u64;
        let cur = SYST::get_current();
        if SCB::is_pendst_pending() && (cur == 0 || cur > RELOAD / 2) {
            wraps += 1;
        }
        let phase = if cur == 0 {
            0
        } else {
            (RELOAD + 1 - cur) as u64
        };
        wraps * (RELOAD as u64 + 1) + phase
    })
}

/// The 64-bit tick counter (owns SysTick).
pub struct Counter {
    _syst: SYST,
    /// Instructions (or cycles) per SysTick tick.
    per_tick: u64,
}

impl Counter {
    /// Starts SysTick on the core clock with the wrap interrupt.
    pub fn start(mut syst: SYST) -> Counter {
        syst.disable_counter();
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(RELOAD);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        // The first tick loads RELOAD into the cleared counter; wait for it so that no reading
        // straddles the start.
        let mut guard = 0u32;
        while SYST::get_current() == 0 && guard < 1_000_000 {
            guard += 1;
        }
        Counter {
            _syst: syst,
            per_tick: 1,
        }
    }

    /// Raw SysTick ticks since start ([`raw_ticks`]).
    pub fn ticks(&mut self) -> u64 {
        raw_ticks()
    }

    /// Measures instructions per tick with a loop of `2 * iterations` instructions
    /// (`subs; bne` per iteration) and uses it from now on. Returns `(ticks, per_tick)`.
    pub fn calibrate(&mut self, iterations: u32) -> (u64, u64) {
        let t0 = self.ticks();
        spin(iterations);
        let t1 = self.ticks();
        let ticks = t1.saturating_sub(t0).max(1);
        let insns = 2 * iterations as u64;
        self.per_tick = (insns + ticks / 2) / ticks;
        PER_TICK.store(self.per_tick.min(u32::MAX as u64) as u32, Ordering::Relaxed);
        (ticks, self.per_tick)
    }

    /// Ticks converted to instructions (cycles).
    pub fn instructions(&mut self) -> u64 {
        self.ticks() * self.per_tick
    }
}

impl core::fmt::Debug for Counter {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Counter")
            .field("per_tick", &self.per_tick)
            .finish()
    }
}

/// Exactly `2 n` instructions: `subs r, #1` and `bne` per iteration.
#[inline(never)]
fn spin(n: u32) {
    if n == 0 {
        return;
    }
    // SAFETY: a register-only countdown loop.
    unsafe {
        core::arch::asm!("1:", "subs {0}, {0}, #1", "bne 1b", inout(reg) n => _, options(nomem, nostack));
    }
}

/// The controller's clock: instructions (cycles) at a nominal 168 MHz.
impl Clock for Counter {
    fn now(&mut self) -> u64 {
        self.instructions()
    }
    fn ticks_per_us(&self) -> u64 {
        168
    }
}
