//! Per-phase accounting of the controller's work: where every instruction of a plan goes, and
//! how many operations (multiply-adds, ratio-test items, pivots) each phase did for it.
//!
//! # Why
//! The controller's time is its instruction count (QEMU `-icount shift=0`) or its cycle count
//! (a board's SysTick). A total per request says how long a plan took, not why: this module
//! splits it over the phases of the work (the policy's layers, the projection state, the LP's
//! pricing, ratio test, factor update and refactorisation, the planner's bookkeeping, the frame
//! and message code), so that each can be held against its operation count.
//!
//! # Cost
//! Off by default. Without the `profile` feature every function here is an empty `#[inline]`
//! function and a [`Span`] is a zero-sized value without `Drop`: instrumented code compiles to
//! what it was, and the image that ships is the image without it. With the feature (the
//! firmware's `profile` feature, the QEMU tests' profiled image), a phase switch reads the
//! clock once and adds two counters (about 25 instructions on the Cortex-M4F).
//!
//! # Clock
//! On `target_arch = "arm"` the clock is the architectural SysTick current-value register
//! (`SYST_CVR`, `0xE000_E018`, present on every ARMv7-M core), which the firmware runs as a
//! free-running 24-bit down-counter from the core clock; differences are taken modulo `2^24`,
//! so a phase must not run `2^24` ticks without a switch (no phase of a plan does: the longest,
//! one LP refactorisation, is a few thousand). Under QEMU one tick is 40 instructions
//! (`firmware/README.md`); on a board, one cycle. Elsewhere there is no clock and only the
//! event and operation counts accumulate.
//!
//! # Model
//! Time is charged *exclusively*: one phase is current at a time; [`span`] makes a phase
//! current until its [`Span`] is dropped, when the phase it interrupted is current again.
//! [`ops`] adds operations to a phase's count. [`reset`] clears every counter and makes
//! [`Phase::Other`] current; [`snapshot`] reads them. The counters are global (one core, no
//! interrupt does accounting).

/// A phase of the controller's work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Phase {
    /// Outside every other phase (the link loop, the firmware's console).
    Other,
    /// Frame decoding and encoding (COBS, CRC, postcard).
    Frame,
    /// The request around the plan: validation, force checks, commands, the reply.
    Request,
    /// The planner's own bookkeeping (nodes, ordering, duplicate checks, snapshots).
    Planner,
    /// The projection state (reset and updates).
    State,
    /// The policy's per-step shared layer-1 blocks (`psi`, `delta`).
    PolicyShared,
    /// The policy's per-candidate layer-1 accumulators (the fold through `U`).
    PolicyFold,
    /// The policy's layer 2 and head (per candidate).
    PolicyTail,
    /// The policy's LP-duals feature.
    PolicyDuals,
    /// The rest of the policy (checks, sorting, scores).
    PolicyOther,
    /// LP set-up: checks, bounds, the residual at the start point.
    LpSetup,
    /// LP refactorisation of the working set (normals and Gauss-Jordan).
    LpRefactor,
    /// LP pricing (the multipliers' signs, the leaving item).
    LpPricing,
    /// LP direction and rates `w = A p`.
    LpDirection,
    /// LP ratio test (both passes and the rate scale).
    LpRatio,
    /// LP step `z += t p`, `r += t w`.
    LpStep,
    /// LP product-form update of the inverse.
    LpUpdate,
    /// LP finish: the residual from the final forces, the drift check.
    LpFinish,
    /// LP snapshot restore (the residual of a stored basis).
    LpRestore,
    /// The branch and bound's own bookkeeping (nodes, bounds, branching).
    Exact,
}

/// Number of phases.
pub const PHASES: usize = Phase::Exact as usize + 1;

impl Phase {
    /// Every phase, in order.
    pub const ALL: [Phase; PHASES] = [
        Phase::Other,
        Phase::Frame,
        Phase::Request,
        Phase::Planner,
        Phase::State,
        Phase::PolicyShared,
        Phase::PolicyFold,
        Phase::PolicyTail,
        Phase::PolicyDuals,
        Phase::PolicyOther,
        Phase::LpSetup,
        Phase::LpRefactor,
        Phase::LpPricing,
        Phase::LpDirection,
        Phase::LpRatio,
        Phase::LpStep,
        Phase::LpUpdate,
        Phase::LpFinish,
        Phase::LpRestore,
        Phase::Exact,
    ];

    /// A short name (no spaces), for the firmware's console and the tests that parse it.
    pub const fn name(self) -> &'static str {
        match self {
            Phase::Other => "other",
            Phase::Frame => "frame",
            Phase::Request => "request",
            Phase::Planner => "planner",
            Phase::State => "state",
            Phase::PolicyShared => "policy.shared",
            Phase::PolicyFold => "policy.fold",
            Phase::PolicyTail => "policy.tail",
            Phase::PolicyDuals => "policy.duals",
            Phase::PolicyOther => "policy.other",
            Phase::LpSetup => "lp.setup",
            Phase::LpRefactor => "lp.refactor",
            Phase::LpPricing => "lp.pricing",
            Phase::LpDirection => "lp.direction",
            Phase::LpRatio => "lp.ratio",
            Phase::LpStep => "lp.step",
            Phase::LpUpdate => "lp.update",
            Phase::LpFinish => "lp.finish",
            Phase::LpRestore => "lp.restore",
            Phase::Exact => "exact",
        }
    }
}

/// The counters of every phase since the last [`reset`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Account {
    /// Clock ticks charged to each phase (exclusive time).
    pub ticks: [u32; PHASES],
    /// Times each phase was entered ([`span`]).
    pub events: [u32; PHASES],
    /// Operations counted for each phase ([`ops`]).
    pub ops: [u32; PHASES],
}

impl Account {
    /// Sum of the ticks of every phase.
    pub fn total_ticks(&self) -> u64 {
        self.ticks.iter().map(|&t| t as u64).sum()
    }
}

pub use imp::{ops, reset, snapshot, span, Span};

#[cfg(not(feature = "profile"))]
mod imp {
    use super::{Account, Phase};

    /// Makes `phase` current until dropped (without the `profile` feature: nothing).
    #[derive(Debug)]
    pub struct Span;

    /// Makes `phase` current until the returned [`Span`] is dropped.
    #[inline(always)]
    pub fn span(_phase: Phase) -> Span {
        Span
    }

    /// Adds `n` operations to `phase`'s count.
    #[inline(always)]
    pub fn ops(_phase: Phase, _n: usize) {}

    /// Clears every counter.
    #[inline(always)]
    pub fn reset() {}

    /// The counters (without the `profile` feature: all zero).
    #[inline(always)]
    pub fn snapshot() -> Account {
        Account::default()
    }
}

#[cfg(feature = "profile")]
mod imp {
    use super::{Account, Phase, PHASES};
    use core::sync::atomic::{AtomicU32, AtomicU8, Ordering::Relaxed};

    #[allow(clippy::declare_interior_mutable_const)]
    const Z: AtomicU32 = AtomicU32::new(0);
    static TICKS: [AtomicU32; PHASES] = [Z; PHASES];
    static EVENTS: [AtomicU32; PHASES] = [Z; PHASES];
    static OPS: [AtomicU32; PHASES] = [Z; PHASES];
    static CURRENT: AtomicU8 = AtomicU8::new(0);
    static LAST: AtomicU32 = AtomicU32::new(0);

    /// The clock: SysTick's current value (a 24-bit down-counter) on ARM, nothing elsewhere.
    #[inline(always)]
    fn now() -> u32 {
        #[cfg(target_arch = "arm")]
        {
            const SYST_CVR: *const u32 = 0xE000_E018 as *const u32;
            // SAFETY: SYST_CVR is the SysTick current-value register of the ARMv7-M
            // architecture (B3.3.2), readable at any time and without side effects.
            unsafe { core::ptr::read_volatile(SYST_CVR) }
        }
        #[cfg(not(target_arch = "arm"))]
        {
            0
        }
    }

    /// Charges the ticks since the last switch to the current phase and makes `next` current.
    #[inline(always)]
    fn switch(next: u8) {
        let t = now();
        let cur = CURRENT.load(Relaxed) as usize;
        // A down-counter: elapsed = last - now, modulo 2^24.
        let dt = LAST.load(Relaxed).wrapping_sub(t) & 0x00FF_FFFF;
        if let Some(c) = TICKS.get(cur) {
            c.store(c.load(Relaxed).wrapping_add(dt), Relaxed);
        }
        LAST.store(t, Relaxed);
        CURRENT.store(next, Relaxed);
    }

    /// Makes a phase current until dropped; then the phase it interrupted is current again.
    #[derive(Debug)]
    pub struct Span {
        prev: u8,
    }

    impl Drop for Span {
        #[inline(always)]
        fn drop(&mut self) {
            switch(self.prev);
        }
    }

    /// Makes `phase` current until the returned [`Span`] is dropped.
    #[inline(always)]
    pub fn span(phase: Phase) -> Span {
        let prev = CURRENT.load(Relaxed);
        let p = phase as usize;
        EVENTS[p].store(EVENTS[p].load(Relaxed).wrapping_add(1), Relaxed);
        switch(phase as u8);
        Span { prev }
    }

    /// Adds `n` operations to `phase`'s count.
    #[inline(always)]
    pub fn ops(phase: Phase, n: usize) {
        let p = phase as usize;
        OPS[p].store(OPS[p].load(Relaxed).wrapping_add(n as u32), Relaxed);
    }

    /// Clears every counter and makes [`Phase::Other`] current.
    pub fn reset() {
        for a in TICKS.iter().chain(&EVENTS).chain(&OPS) {
            a.store(0, Relaxed);
        }
        CURRENT.store(Phase::Other as u8, Relaxed);
        LAST.store(now(), Relaxed);
    }

    /// The counters, the current phase's ticks charged up to now.
    pub fn snapshot() -> Account {
        switch(CURRENT.load(Relaxed));
        let mut a = Account::default();
        for p in 0..PHASES {
            a.ticks[p] = TICKS[p].load(Relaxed);
            a.events[p] = EVENTS[p].load(Relaxed);
            a.ops[p] = OPS[p].load(Relaxed);
        }
        a
    }
}

#[cfg(all(test, feature = "profile"))]
mod tests {
    use super::*;

    #[test]
    fn spans_nest_and_count() {
        reset();
        {
            let _a = span(Phase::LpRatio);
            ops(Phase::LpRatio, 708);
            {
                let _b = span(Phase::LpStep);
                ops(Phase::LpStep, 354);
            }
        }
        let a = snapshot();
        assert_eq!(a.events[Phase::LpRatio as usize], 1);
        assert_eq!(a.events[Phase::LpStep as usize], 1);
        assert_eq!(a.ops[Phase::LpRatio as usize], 708);
        assert_eq!(a.ops[Phase::LpStep as usize], 354);
        reset();
        assert_eq!(snapshot(), Account::default());
    }
}
