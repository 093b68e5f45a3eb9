//! What the board found at boot, kept for the controller's replies: the reset cause
//! ([`crate::ResetCause`]) and the core clock the chip runs on (the STM32's clock set-up
//! falls back to the HSI when the PLL does not lock, as on QEMU's `netduinoplus2`, which
//! models no RCC). Each image records it once at boot ([`record`]); [`boot_status`] and
//! [`crate::reset_cause`] read it from anywhere (`Info` / `Status` handlers).

use crate::reset::ResetCause;
use core::sync::atomic::{AtomicU32, AtomicU8, Ordering};

/// Where the core clock comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum ClockSource {
    /// Not recorded yet.
    Unknown = 0,
    /// A fixed board clock (QEMU's `mps2-an386`: 25 MHz).
    Fixed = 1,
    /// The PLL at its configured frequency (STM32: 168 MHz from the HSI).
    Pll = 2,
    /// The PLL did not lock (or the switch did not take): the internal RC oscillator (STM32:
    /// 16 MHz HSI), about 10 times slower for every request.
    HsiFallback = 3,
}

impl ClockSource {
    /// The one-byte code for a reply.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The source of a code (`Unknown` for a code no source has).
    pub fn from_code(code: u8) -> ClockSource {
        match code {
            1 => ClockSource::Fixed,
            2 => ClockSource::Pll,
            3 => ClockSource::HsiFallback,
            _ => ClockSource::Unknown,
        }
    }

    /// A short lower-case name.
    pub const fn name(self) -> &'static str {
        match self {
            ClockSource::Unknown => "unknown",
            ClockSource::Fixed => "fixed",
            ClockSource::Pll => "pll",
            ClockSource::HsiFallback => "hsi-fallback",
        }
    }
}

/// The board's state at boot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BootStatus {
    /// Why the chip last reset.
    pub reset: ResetCause,
    /// Where the core clock comes from.
    pub clock: ClockSource,
    /// The core clock (Hz).
    pub core_hz: u32,
}

static RESET: AtomicU8 = AtomicU8::new(ResetCause::Unknown as u8);
static CLOCK: AtomicU8 = AtomicU8::new(ClockSource::Unknown as u8);
static CORE_HZ: AtomicU32 = AtomicU32::new(0);

/// Records the board's state (once, at boot).
pub fn record(s: BootStatus) {
    RESET.store(s.reset.code(), Ordering::Relaxed);
    CLOCK.store(s.clock.code(), Ordering::Relaxed);
    CORE_HZ.store(s.core_hz, Ordering::Relaxed);
}

/// The board's state as recorded at boot (all unknown before).
pub fn boot_status() -> BootStatus {
    BootStatus {
        reset: ResetCause::from_code(RESET.load(Ordering::Relaxed)).unwrap_or(ResetCause::Unknown),
        clock: ClockSource::from_code(CLOCK.load(Ordering::Relaxed)),
        core_hz: CORE_HZ.load(Ordering::Relaxed),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_status_recorded_at_boot_is_what_the_replies_read() {
        for c in [
            ClockSource::Unknown,
            ClockSource::Fixed,
            ClockSource::Pll,
            ClockSource::HsiFallback,
        ] {
            assert_eq!(ClockSource::from_code(c.code()), c);
        }
        let s = BootStatus {
            reset: ResetCause::Watchdog,
            clock: ClockSource::HsiFallback,
            core_hz: 16_000_000,
        };
        record(s);
        assert_eq!(boot_status(), s);
        assert_eq!(crate::reset_cause(), ResetCause::Watchdog);
    }
}
