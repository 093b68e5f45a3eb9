//! The controller's sense of time: a monotonic tick counter ([`Clock`]) for the planner's
//! deadline and the timing figures, and [`NoClock`] for setups without one.
//!
//! Its own module at the bottom of the core because both the planner ([`crate::plan`], which
//! checks the deadline) and the controller ([`crate::controller`], which times requests) take
//! one, and the planner must not depend on the controller built on top of it.

/// A monotonic clock for the deadline and the timing figures.
///
/// Ticks are the controller's CPU cycles where it can count them (the STM32's SysTick on the
/// core clock); under QEMU with `-icount shift=0` they are guest instructions, the stand-in for
/// cycles (see `firmware/README.md`); on the desktop, nanoseconds.
pub trait Clock {
    /// Ticks since an arbitrary start.
    fn now(&mut self) -> u64;
    /// Ticks per microsecond (168 for a 168 MHz core).
    fn ticks_per_us(&self) -> u64;
}

/// A clock for setups without a deadline (always 0).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoClock;

impl Clock for NoClock {
    fn now(&mut self) -> u64 {
        0
    }
    fn ticks_per_us(&self) -> u64 {
        1
    }
}
