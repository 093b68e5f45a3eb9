//! The MPU guard below SRAM: one no-access region over the 256 MiB under the start of SRAM.
//!
//! `flip-link` puts the stack at the bottom of SRAM, so a stack overflow runs below
//! `0x20000000`. Whether that faults by itself depends on the bus: QEMU's `mps2-an386` maps a
//! "reserved" device that reads zero and ignores writes over 0x01010000-0x1fffffff (measured:
//! without the guard an overflow ran silently down to 0x1fe5ac38), and an STM32F4 has its
//! system memory and option bytes just below SRAM (0x1fff0000-0x1fffc00f). The guard makes
//! every access there a MemManage fault (escalated to HardFault) on both, whatever the frame
//! size, and costs no RAM: code (0x00000000 / 0x08000000), SRAM and the peripherals are
//! outside it, and the default memory map stays on for everything else (`PRIVDEFENA`). The
//! STM32's CCM RAM (0x10000000), which the images do not use, is inside it.
//!
//! Written against [`Regs`] at the MPU's registers (ARMv7-M B3.5), unit-tested on the host;
//! [`enable_guard`] runs it on the target.

use crate::regs::Regs;

/// The MPU's registers (`MPU_TYPE`) in the System Control Space.
pub const BASE: usize = 0xE000_ED90;
/// `MPU_TYPE`: `DREGION` (bits 15:8), the number of data regions (0: no MPU).
pub const TYPE: usize = 0x00;
/// `MPU_CTRL`.
pub const CTRL: usize = 0x04;
/// `MPU_RNR`: the region the next `RBAR` / `RASR` accesses select.
pub const RNR: usize = 0x08;
/// `MPU_RBAR`: the region's base address.
pub const RBAR: usize = 0x0C;
/// `MPU_RASR`: the region's attributes, size and enable.
pub const RASR: usize = 0x10;
/// `MPU_CTRL`: the MPU on.
pub const CTRL_ENABLE: u32 = 1 << 0;
/// `MPU_CTRL`: the default memory map for every address no region covers (privileged).
pub const CTRL_PRIVDEFENA: u32 = 1 << 2;
/// `MPU_RASR`: never execute.
pub const RASR_XN: u32 = 1 << 28;
/// `MPU_RASR`: the region on.
pub const RASR_ENABLE: u32 = 1;
/// log2 of the guard's size: 256 MiB.
pub const GUARD_LOG2: u32 = 28;

/// Why the guard could not be set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MpuError {
    /// The core has no MPU (`MPU_TYPE.DREGION` is 0).
    NoMpu,
    /// SRAM does not start on a 256 MiB boundary (the region must be aligned to its size).
    Unaligned(u32),
}

impl core::fmt::Display for MpuError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MpuError::NoMpu => f.write_str("mpu: the core has none"),
            MpuError::Unaligned(a) => write!(f, "mpu: SRAM at {a:#010x} is not 256 MiB aligned"),
        }
    }
}

/// Programs region 0 as the no-access guard below `sram_start` and turns the MPU on (the
/// caller then needs `DSB; ISB` on the target); the guarded range `[lo, hi)`.
pub fn guard_below(regs: &mut impl Regs, sram_start: u32) -> Result<(u32, u32), MpuError> {
    let size = 1u32 << GUARD_LOG2;
    if !sram_start.is_multiple_of(size) || sram_start < size {
        return Err(MpuError::Unaligned(sram_start));
    }
    if (regs.read(TYPE) >> 8) & 0xFF == 0 {
        return Err(MpuError::NoMpu);
    }
    let base = sram_start - size;
    regs.write(CTRL, 0);
    regs.write(RNR, 0);
    regs.write(RBAR, base);
    // AP = 0b000 (no access at any privilege), TEX/S/C/B = 0, SIZE = log2 - 1.
    regs.write(RASR, RASR_XN | ((GUARD_LOG2 - 1) << 1) | RASR_ENABLE);
    regs.write(CTRL, CTRL_ENABLE | CTRL_PRIVDEFENA);
    Ok((base, sram_start))
}

/// [`guard_below`] on this core's MPU, below the SRAM of the memory map (`_sram_start`),
/// with the barriers that make it take effect (target only).
#[cfg(target_os = "none")]
pub fn enable_guard() -> Result<(u32, u32), MpuError> {
    extern "C" {
        static mut _sram_start: u32;
    }
    // SAFETY: the MPU's registers in the System Control Space; only the boot code drives
    // them, before anything else runs.
    let mut regs = unsafe { crate::regs::Mmio::new(BASE) };
    let r = guard_below(&mut regs, core::ptr::addr_of_mut!(_sram_start) as u32);
    cortex_m::asm::dsb();
    cortex_m::asm::isb();
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::regs::sim::Sim;
    use std::vec;

    #[test]
    fn the_guard_covers_the_256_mib_below_sram_and_nothing_else() {
        let mut sim = Sim::new(|_, _| {});
        sim.mem[TYPE / 4] = 8 << 8; // Cortex-M4: 8 regions
        assert_eq!(
            guard_below(&mut &mut sim, 0x2000_0000),
            Ok((0x1000_0000, 0x2000_0000))
        );
        assert_eq!(
            sim.writes,
            vec![
                (CTRL, 0),
                (RNR, 0),
                (RBAR, 0x1000_0000),
                (RASR, (1 << 28) | (27 << 1) | 1),
                (CTRL, 0b101),
            ]
        );
        // The region is aligned to its size and ends at SRAM: code at 0x0 and 0x08000000 is
        // outside, and so is SRAM.
        let (lo, hi) = (0x1000_0000u32, 0x2000_0000u32);
        assert_eq!(lo % (1 << GUARD_LOG2), 0);
        for code in [0x0000_0000u32, 0x0800_0000, 0x080F_FFFF] {
            assert!(!(lo..hi).contains(&code));
        }
        let mut none = Sim::new(|_, _| {});
        assert_eq!(
            guard_below(&mut &mut none, 0x2000_0000),
            Err(MpuError::NoMpu)
        );
        assert!(none.writes.is_empty());
        assert_eq!(
            guard_below(&mut &mut sim, 0x2000_1000),
            Err(MpuError::Unaligned(0x2000_1000))
        );
    }
}
