//! The target-independent part of the controller image's board support (crate `board`): the
//! UART drivers of the QEMU board and the STM32F407 behind the core's `Link`, written against
//! a register trait so that their register logic is unit-tested on the host
//! (`cargo test -p firmware`), and the console's fixed-point float display. The binary
//! (`src/main.rs`) binds them to the real addresses.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

pub mod fixed;
pub mod uart;
