//! The controller images' board library (crate `board`): everything the two binaries
//! (`src/bin/mps2_an386.rs`, QEMU's Cortex-M4F board with semihosting; `src/bin/stm32f4.rs`,
//! an STM32F405/407) share, so that each binary only binds it to its addresses.
//!
//! Target-independent, unit-tested on the host (`cargo test -p firmware`):
//! - [`regs`]: the register trait every driver is written against, and the simulated
//!   registers of the tests;
//! - [`uart`]: the CMSDK UART and the STM32 USART behind the core's `Link`, and the STM32's
//!   clock and pin set-up;
//! - [`watchdog`]: the CMSDK watchdog and the STM32 IWDG behind [`watchdog::Watchdog`], and
//!   the link adaptor through which the request loops feed them;
//! - [`reset`] and [`status`]: the reset cause ([`ResetCause`], [`reset_cause`]) and the
//!   clock the chip booted on, for the controller's replies;
//! - [`boot`], [`model`], [`bank`]: the model in flash, the controller made from it, the
//!   recording actuator bank;
//! - [`selfcheck`], [`console`], [`fixed`]: the QEMU image's self-check and console lines;
//! - [`fault`], [`mpu`]: the HardFault entry (a trampoline that survives a stack overflow)
//!   and its report, and the MPU guard that makes an overflow fault on every board.
//!
//! - [`mps2`]: the QEMU image's modes (their serving loops are target only).
//!
//! Target only (`thumbv7em-none-eabihf`): [`counter`] (SysTick), [`stack`] (layout and peak
//! by painting), [`semi`] and [`link`] (semihosting I/O and the file link).
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

pub mod bank;
pub mod boot;
pub mod console;
pub mod fault;
pub mod fixed;
pub mod model;
pub mod mps2;
pub mod mpu;
pub mod regs;
pub mod reset;
pub mod selfcheck;
pub mod status;
pub mod uart;
pub mod watchdog;

#[cfg(target_os = "none")]
pub mod counter;
#[cfg(target_os = "none")]
pub mod link;
#[cfg(target_os = "none")]
pub mod semi;
#[cfg(target_os = "none")]
pub mod stack;

pub use reset::ResetCause;
pub use watchdog::Watchdog;

/// Why the chip last reset, as found at boot (for `Info` / `Status`).
pub fn reset_cause() -> ResetCause {
    status::boot_status().reset
}
