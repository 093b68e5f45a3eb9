//! Why the chip last reset ([`ResetCause`]), from what the chip says and what the image noted
//! before it went down, for the controller to report (`Info` / `Status`) after a reset.
//!
//! Two sources:
//! - **The chip.** The STM32F4 latches reset flags in `RCC_CSR` (RM0090, section 7.3.21):
//!   power-on/brown-out, pin, software, independent and window watchdog, low-power. They are
//!   read and cleared ([`stm32::take`]) at boot. The Cortex-M4 core itself keeps no reset
//!   cause, and QEMU models neither the STM32's RCC (reads 0, no flags) nor anything on
//!   `mps2-an386` that survives a reset (the CMSDK watchdog clears its own status on reset).
//! - **The reset record**: two words at the end of SRAM (`_reset_record`, placed in
//!   `memory-*.x` outside every section, so that neither the runtime's `.bss` zeroing nor
//!   QEMU's reload of the ELF's segments on a system reset touches them). At boot the image
//!   reads it ([`take`]) and marks it "running"; the paths that end a run note why first
//!   ([`note`]): the HardFault and panic handlers ([`ResetCause::Fault`]), the watchdog's
//!   early-warning interrupt on `mps2-an386` ([`ResetCause::Watchdog`]), a requested reset
//!   ([`ResetCause::Software`]). SRAM keeps its content through a reset but not through a
//!   power cycle, so a record without its check word means the power went away.
//!
//! Limits: a reset nobody noted and the chip does not flag (a debugger's or QEMU's
//! `system_reset` on `mps2-an386`) is [`ResetCause::Unknown`]; on `mps2-an386` a power-on is
//! inferred (no valid record), not read; an overflow of the record's words by a wild write
//! before a reset makes the record invalid, which reads as a power-on.

/// Why the chip last reset: the core's type, as `info` and `status` report it.
pub use sapo_core::wire::msg::ResetCause;

/// The reset record's first word when it is valid.
pub const MAGIC: u32 = 0x5A90_C0DE;
/// The state word while the image runs and nothing was noted.
const RUNNING: u32 = 0xA5;

/// What the reset record said at boot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Noted {
    /// No valid record: SRAM lost its content (power-on) or was never written.
    Nothing,
    /// The previous run was up and noted nothing before the reset.
    Running,
    /// The previous run noted this cause before the reset.
    Cause(ResetCause),
}

/// The two words of the reset record (volatile on the target, an array in the tests).
pub trait Words {
    /// Word `i` (0 or 1).
    fn load(&mut self, i: usize) -> u32;
    /// Sets word `i` (0 or 1).
    fn store(&mut self, i: usize, v: u32);
}

impl Words for [u32; 2] {
    fn load(&mut self, i: usize) -> u32 {
        self[i & 1]
    }
    fn store(&mut self, i: usize, v: u32) {
        self[i & 1] = v;
    }
}

/// The state word with its complement in the upper half (a check against stale SRAM).
const fn state_word(state: u32) -> u32 {
    (state & 0xFFFF) | ((!state & 0xFFFF) << 16)
}

/// Reads the record and marks it "running" for this boot.
pub fn take(w: &mut impl Words) -> Noted {
    let (magic, word) = (w.load(0), w.load(1));
    let state = word & 0xFFFF;
    let noted = if magic != MAGIC || word != state_word(state) {
        Noted::Nothing
    } else if state == RUNNING {
        Noted::Running
    } else {
        match u8::try_from(state).ok().and_then(ResetCause::from_code) {
            Some(c) => Noted::Cause(c),
            None => Noted::Nothing,
        }
    };
    w.store(0, MAGIC);
    w.store(1, state_word(RUNNING));
    noted
}

/// Notes `cause` for the next boot (call just before the reset it explains).
pub fn note(w: &mut impl Words, cause: ResetCause) {
    w.store(0, MAGIC);
    w.store(1, state_word(cause.code() as u32));
}

/// The cause from the record alone (`mps2-an386`, and an STM32 whose RCC shows no flag).
pub fn from_record(noted: Noted) -> ResetCause {
    match noted {
        Noted::Nothing => ResetCause::PowerOn,
        Noted::Running => ResetCause::Unknown,
        Noted::Cause(c) => c,
    }
}

/// The STM32F4's reset flags (`RCC_CSR`).
pub mod stm32 {
    use super::{from_record, Noted, ResetCause};
    use crate::regs::Regs;

    /// `RCC_CSR`, offset from the RCC's base.
    pub const RCC_CSR: usize = 0x74;
    /// Remove (clear) the reset flags.
    pub const RMVF: u32 = 1 << 24;
    /// Brown-out reset.
    pub const BORRSTF: u32 = 1 << 25;
    /// NRST pin reset (also set by every internal reset, which drives the pin).
    pub const PINRSTF: u32 = 1 << 26;
    /// Power-on/power-down reset.
    pub const PORRSTF: u32 = 1 << 27;
    /// Software reset (AIRCR.SYSRESETREQ).
    pub const SFTRSTF: u32 = 1 << 28;
    /// Independent watchdog reset.
    pub const IWDGRSTF: u32 = 1 << 29;
    /// Window watchdog reset.
    pub const WWDGRSTF: u32 = 1 << 30;
    /// Low-power management reset.
    pub const LPWRRSTF: u32 = 1 << 31;

    /// The cause from the flags and the record. A watchdog flag wins; then power-on; a
    /// software reset is a fault if the record says so (the fault handlers reset by
    /// software); the pin flag alone is the pin. No flag at all (QEMU's unmodelled RCC):
    /// the record alone ([`from_record`]).
    pub fn cause(csr: u32, noted: Noted) -> ResetCause {
        if csr & (IWDGRSTF | WWDGRSTF) != 0 {
            ResetCause::Watchdog
        } else if csr & (PORRSTF | BORRSTF) != 0 {
            ResetCause::PowerOn
        } else if csr & SFTRSTF != 0 {
            match noted {
                Noted::Cause(ResetCause::Fault) => ResetCause::Fault,
                _ => ResetCause::Software,
            }
        } else if csr & LPWRRSTF != 0 {
            ResetCause::Unknown
        } else if csr & PINRSTF != 0 {
            ResetCause::Pin
        } else {
            from_record(noted)
        }
    }

    /// Reads `RCC_CSR`, clears its flags (`RMVF`, so that the next boot sees only its own)
    /// and returns the cause with the record's.
    pub fn take(rcc: &mut impl Regs, noted: Noted) -> ResetCause {
        let csr = rcc.read(RCC_CSR);
        rcc.modify(RCC_CSR, 0, RMVF);
        cause(csr, noted)
    }
}

/// The reset record in SRAM (target only): the two words at `_reset_record` (`memory-*.x`).
#[cfg(target_os = "none")]
#[derive(Debug)]
pub struct Record;

#[cfg(target_os = "none")]
extern "C" {
    static mut _reset_record: [u32; 2];
}

#[cfg(target_os = "none")]
impl Words for Record {
    fn load(&mut self, i: usize) -> u32 {
        // SAFETY: `_reset_record` is two words of SRAM that no section covers (memory-*.x);
        // volatile, since the next boot reads what this one wrote.
        unsafe {
            core::ptr::read_volatile(
                core::ptr::addr_of_mut!(_reset_record)
                    .cast::<u32>()
                    .add(i & 1),
            )
        }
    }
    fn store(&mut self, i: usize, v: u32) {
        // SAFETY: as for `load`.
        unsafe {
            core::ptr::write_volatile(
                core::ptr::addr_of_mut!(_reset_record)
                    .cast::<u32>()
                    .add(i & 1),
                v,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::regs::sim::Sim;

    #[test]
    fn codes_round_trip_and_names_are_distinct() {
        for c in ResetCause::ALL {
            assert_eq!(ResetCause::from_code(c.code()), Some(c));
        }
        assert_eq!(ResetCause::from_code(6), None);
        let mut names: std::vec::Vec<_> = ResetCause::ALL.iter().map(|c| c.name()).collect();
        names.dedup();
        assert_eq!(names.len(), 6);
        assert_eq!(std::format!("{}", ResetCause::PowerOn), "power-on");
    }

    #[test]
    fn the_record_survives_one_reset_and_is_marked_running() {
        // SRAM after a power cycle: zero (QEMU) or noise.
        for junk in [[0, 0], [0xFFFF_FFFF, 0xFFFF_FFFF], [MAGIC, 0x1234_0005]] {
            let mut w = junk;
            assert_eq!(take(&mut w), Noted::Nothing, "{junk:x?}");
            assert_eq!(take(&mut w), Noted::Running, "marked running by the boot");
        }
        let mut w = [0u32; 2];
        take(&mut w);
        note(&mut w, ResetCause::Watchdog);
        assert_eq!(take(&mut w), Noted::Cause(ResetCause::Watchdog));
        assert_eq!(take(&mut w), Noted::Running, "read once");
        // A code no cause has reads as nothing.
        let mut w = [MAGIC, state_word(77)];
        assert_eq!(take(&mut w), Noted::Nothing);
        assert_eq!(from_record(Noted::Nothing), ResetCause::PowerOn);
        assert_eq!(from_record(Noted::Running), ResetCause::Unknown);
        assert_eq!(
            from_record(Noted::Cause(ResetCause::Fault)),
            ResetCause::Fault
        );
    }

    #[test]
    fn stm32_flags_name_the_cause_and_are_cleared() {
        use stm32::*;
        let f = Noted::Cause(ResetCause::Fault);
        // Every internal reset also sets PINRSTF (it drives NRST).
        let cases = [
            (
                PORRSTF | PINRSTF | BORRSTF,
                Noted::Nothing,
                ResetCause::PowerOn,
            ),
            (IWDGRSTF | PINRSTF, Noted::Running, ResetCause::Watchdog),
            (WWDGRSTF | PINRSTF, Noted::Running, ResetCause::Watchdog),
            (SFTRSTF | PINRSTF, Noted::Running, ResetCause::Software),
            (
                SFTRSTF | PINRSTF,
                Noted::Cause(ResetCause::Software),
                ResetCause::Software,
            ),
            (SFTRSTF | PINRSTF, f, ResetCause::Fault),
            (PINRSTF, Noted::Running, ResetCause::Pin),
            (LPWRRSTF | PINRSTF, Noted::Running, ResetCause::Unknown),
            // QEMU: no RCC, no flags; the record alone.
            (0, Noted::Nothing, ResetCause::PowerOn),
            (0, f, ResetCause::Fault),
            (0, Noted::Running, ResetCause::Unknown),
        ];
        for (csr, noted, want) in cases {
            assert_eq!(cause(csr, noted), want, "{csr:#010x} {noted:?}");
        }
        let mut rcc = Sim::new(|_, _| {});
        rcc.mem[RCC_CSR / 4] = IWDGRSTF | PINRSTF | 0x3; // LSION, LSIRDY kept
        assert_eq!(take(&mut &mut rcc, Noted::Running), ResetCause::Watchdog);
        assert_eq!(
            rcc.writes,
            std::vec![(RCC_CSR, IWDGRSTF | PINRSTF | 0x3 | RMVF)]
        );
    }
}
