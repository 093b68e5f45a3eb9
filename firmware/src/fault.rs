//! The HardFault entry both images use, and what it reports.
//!
//! The stack sits below the statics (`flip-link`, see `firmware/README.md`), so an overflow
//! runs off the bottom of SRAM into unmapped addresses and faults; nothing above it is
//! written. The fault is taken with the stack pointer still below SRAM, where the core could
//! not even push its exception frame: any handler that pushed a register would fault again
//! (lockup). So [`hard_fault_entry!`] defines the vector's `HardFault` in assembly: it keeps
//! the faulting stack pointer and `EXC_RETURN`, drops a lazily preserved FP context (its save
//! area is at that stack pointer), moves the stack pointer back to the top of the stack
//! (`_stack_start`: the handler never returns, so the frames there are dead) and only then
//! calls the board's handler with both. [`FaultInfo`] reads the fault status registers and
//! says whether it was a stack overflow.

use core::fmt;

/// Defines the `HardFault` vector as a trampoline to `$handler`, an `extern "C" fn(sp: u32,
/// exc_return: u32) -> !` that runs on a fresh stack (see the module docs).
#[macro_export]
macro_rules! hard_fault_entry {
    ($handler:path) => {
        core::arch::global_asm!(
            ".pushsection .HardFault.sapo, \"ax\", %progbits",
            ".global HardFault",
            ".type HardFault, %function",
            ".thumb_func",
            "HardFault:",
            "mrs r0, msp",
            "mov r1, lr",
            // FPCCR.LSPACT = 0: no lazy FP save into the faulting stack.
            "movw r2, #0xEF34",
            "movt r2, #0xE000",
            "ldr r3, [r2]",
            "bic r3, r3, #1",
            "str r3, [r2]",
            "movw r2, :lower16:_stack_start",
            "movt r2, :upper16:_stack_start",
            "msr msp, r2",
            "b {handler}",
            ".size HardFault, . - HardFault",
            ".popsection",
            handler = sym $handler,
        );
    };
}

/// `CFSR`: the BusFault address register holds the faulting address.
pub const CFSR_BFARVALID: u32 = 1 << 15;
/// `CFSR`: the MemManage address register holds the faulting address.
pub const CFSR_MMARVALID: u32 = 1 << 7;
/// `CFSR`: a BusFault on exception entry stacking.
pub const CFSR_STKERR: u32 = 1 << 12;

/// What a HardFault left behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FaultInfo {
    /// The stack pointer when the fault was taken (after the core's attempt to stack).
    pub sp: u32,
    /// `EXC_RETURN` of the fault.
    pub exc_return: u32,
    /// Configurable fault status (MemManage, BusFault, UsageFault).
    pub cfsr: u32,
    /// HardFault status.
    pub hfsr: u32,
    /// The faulting data address, when the status says it is valid.
    pub address: Option<u32>,
    /// The stacked program counter, when the exception frame is inside the stack.
    pub pc: Option<u32>,
    /// The stack's lowest address.
    pub floor: u32,
    /// The stack's top (its initial pointer).
    pub top: u32,
}

impl FaultInfo {
    /// Whether the stack ran out: the stack pointer is below the stack's floor.
    pub fn stack_overflow(&self) -> bool {
        self.sp < self.floor
    }

    /// The fault as the registers show it, with the stacked PC when the frame at `sp` lies
    /// inside the stack (`read` reads a word of it).
    pub fn from_registers(
        sp: u32,
        exc_return: u32,
        (cfsr, hfsr, mmfar, bfar): (u32, u32, u32, u32),
        (floor, top): (u32, u32),
        read: impl FnOnce(u32) -> u32,
    ) -> FaultInfo {
        let address = if cfsr & CFSR_BFARVALID != 0 {
            Some(bfar)
        } else if cfsr & CFSR_MMARVALID != 0 {
            Some(mmfar)
        } else {
            None
        };
        let frame_ok = sp >= floor && sp.saturating_add(32) <= top && sp.is_multiple_of(4);
        FaultInfo {
            sp,
            exc_return,
            cfsr,
            hfsr,
            address,
            pc: frame_ok.then(|| read(sp + 24)),
            floor,
            top,
        }
    }

    /// The fault of this run (target only): the SCB's fault registers and the stack's bounds.
    #[cfg(target_os = "none")]
    pub fn capture(sp: u32, exc_return: u32) -> FaultInfo {
        let reg = |a: usize| {
            // SAFETY: the SCB's fault status and address registers (ARMv7-M B3.2), read only.
            unsafe { core::ptr::read_volatile(a as *const u32) }
        };
        let regs = (
            reg(0xE000_ED28),
            reg(0xE000_ED2C),
            reg(0xE000_ED34),
            reg(0xE000_ED38),
        );
        let l = crate::stack::layout();
        FaultInfo::from_registers(sp, exc_return, regs, (l.floor as u32, l.top as u32), |a| {
            // SAFETY: `from_registers` reads only a word of the frame inside the stack.
            unsafe { core::ptr::read_volatile(a as *const u32) }
        })
    }
}

impl fmt::Display for FaultInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.stack_overflow() {
            write!(
                f,
                "HardFault: stack overflow: SP {:#010x} below the stack's floor {:#010x} (stack {:#010x}..{:#010x})",
                self.sp, self.floor, self.floor, self.top
            )?;
        } else {
            f.write_str("HardFault: ")?;
            match self.pc {
                Some(pc) => write!(f, "PC {pc:#010x}, SP {:#010x}", self.sp)?,
                None => write!(f, "SP {:#010x} (no frame)", self.sp)?,
            }
        }
        write!(f, "; CFSR {:#010x}, HFSR {:#010x}", self.cfsr, self.hfsr)?;
        if let Some(a) = self.address {
            write!(f, ", fault address {a:#010x}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::format;

    #[test]
    fn an_overflow_is_named_and_a_frame_outside_the_stack_is_not_read() {
        let (floor, top) = (0x2000_0000, 0x2000_8000);
        // Stacking failed below SRAM: a precise BusFault at 0x1ffffffc, then STKERR.
        let f = FaultInfo::from_registers(
            0x1FFF_FFD8,
            0xFFFF_FFE9,
            (
                CFSR_BFARVALID | CFSR_STKERR | (1 << 9),
                1 << 30,
                0,
                0x1FFF_FFFC,
            ),
            (floor, top),
            |_| panic!("the frame below the stack is not read"),
        );
        assert!(f.stack_overflow());
        assert_eq!(f.pc, None);
        assert_eq!(f.address, Some(0x1FFF_FFFC));
        let s = format!("{f}");
        assert!(
            s.starts_with(
                "HardFault: stack overflow: SP 0x1fffffd8 below the stack's floor 0x20000000"
            ),
            "{s}"
        );
        assert!(s.ends_with("fault address 0x1ffffffc"), "{s}");
        // An ordinary fault inside the stack: the stacked PC is reported.
        let f = FaultInfo::from_registers(
            0x2000_7F00,
            0xFFFF_FFF9,
            (1 << 16, 1 << 30, 0, 0),
            (floor, top),
            |a| {
                assert_eq!(a, 0x2000_7F18);
                0x0000_1234
            },
        );
        assert!(!f.stack_overflow());
        assert_eq!(
            format!("{f}"),
            "HardFault: PC 0x00001234, SP 0x20007f00; CFSR 0x00010000, HFSR 0x40000000"
        );
    }
}
