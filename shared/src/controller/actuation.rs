//! The actuation state machine: what the actuators are commanded, tick by tick.
//!
//! The request loop ([`crate::controller::Controller`]) only sets *targets* (`apply`: a
//! plan's forces, `hold`: the present forces, `release`: zero); the control tick
//! ([`Actuation::tick`], a timer interrupt in the firmware, simulated time in the sim) moves
//! every commanded force towards its target by at most `ramp rate x tick` and commands the
//! bank. So at no tick does a commanded force leave its bounds (targets are checked, and every
//! step lies between a force and its target) or change by more than the ramp allows, on the
//! way in and on the way out (the realised change is checked in f64 against the step, so f32
//! rounding cannot exceed it).
//!
//! The tick also watches the host and the request loop:
//! - **Heartbeat.** While any force is non-zero (or moving) the host must show it is alive:
//!   every request that decodes with this protocol counts (any endpoint, a retry too; a frame
//!   that fails its CRC, does not decode or names another protocol does not: garbage on the
//!   cable must not keep the actuators pushing). While the controller is computing a reply the
//!   host is waiting, so silence is counted from the reply. After the configured timeout
//!   without one the tick takes the configured [`SafeAction`] (hold where it is, or ramp to
//!   zero at the ramp rate) and latches [`Fault::HeartbeatLost`] until a `clear`.
//! - **A hung request loop.** The loop pulses every time it comes back to its link
//!   ([`Actuation::pulse`]). When it has not for [`Limits::hang_ticks`] (longer than any
//!   request), the tick latches [`Fault::Hung`] and ramps every force to zero. The hardware
//!   watchdog is fed by the tick ([`Actuation::tick`] says when): while the loop pulses, and
//!   while a hung loop's ramp to zero is still under way; then feeding stops and the watchdog
//!   resets the chip with every force already at zero. A tick that itself stops (interrupts
//!   off, a lockup) stops feeding at once.
//! - **An actuator fault** (the bank refuses a command): latched [`Fault::Actuator`], every
//!   force ramps to zero.
//!
//! The witness figures ([`Actuation::peak_force`], [`Actuation::peak_step`]) are taken where
//! the commands go out, from what was sent, independently of the ramp's own arithmetic.

use crate::controller::ActuatorBank;
use crate::wire::msg::{ConfigureRequest, Fault, ResetCause, SafeAction, State, Status};
use crate::M_MAX;

/// What the image fixes: the tick, the fastest ramp, the hang limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// The control tick's period (microseconds).
    pub tick_us: u32,
    /// The fastest ramp a `configure` may set (lbf/s).
    pub max_ramp_lbf_s: f32,
    /// Ticks without a pulse from the request loop after which it counts as hung (longer than
    /// the longest request).
    pub hang_ticks: u32,
}

impl Limits {
    /// 1 ms ticks, at most 10,000 lbf/s, hung after 5 s.
    pub const DEFAULT: Limits = Limits {
        tick_us: 1000,
        max_ramp_lbf_s: 10_000.0,
        hang_ticks: 5000,
    };
}

/// The settings a `configure` changes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Ramp rate (lbf/s).
    pub ramp_lbf_s: f32,
    /// Heartbeat timeout (ms).
    pub heartbeat_ms: u32,
    /// The safe action on a lost heartbeat.
    pub on_loss: SafeAction,
}

impl Settings {
    /// 200 lbf/s, a 1 s heartbeat, ramp to zero on loss.
    pub const DEFAULT: Settings = Settings {
        ramp_lbf_s: 200.0,
        heartbeat_ms: 1000,
        on_loss: SafeAction::Release,
    };
}

/// The longest heartbeat timeout (ms).
pub const HEARTBEAT_MAX_MS: u32 = 60_000;
/// The shortest heartbeat timeout, in ticks.
pub const HEARTBEAT_MIN_TICKS: u32 = 10;

/// The commanded forces, their targets and the watch on host and request loop (module docs).
/// About 400 bytes; `const`-constructible for a `static`.
#[derive(Clone, Debug)]
pub struct Actuation {
    m: usize,
    lo: [f32; M_MAX],
    hi: [f32; M_MAX],
    limits: Limits,
    settings: Settings,
    step: f32,
    heartbeat_ticks: u32,
    commanded: [f32; M_MAX],
    target: [f32; M_MAX],
    moving: bool,
    applied: u32,
    latched: Option<Fault>,
    last_fault: Option<Fault>,
    tick: u32,
    silent: u32,
    busy: bool,
    since_pulse: u32,
    heard_at: u32,
    latched_at: u32,
    safe_at: u32,
    peak_force: f32,
    peak_step: f32,
    reset: ResetCause,
}

/// A force strictly one f32 step from `x` towards `c`.
fn toward(x: f32, c: f32) -> f32 {
    let b = x.to_bits();
    let up = c > x;
    if x == 0.0 {
        let tiny = f32::from_bits(1);
        return if up { tiny } else { -tiny };
    }
    // Away from zero is +1 in the bits of the magnitude, towards zero -1.
    let away = up == (x > 0.0);
    f32::from_bits(if away { b + 1 } else { b - 1 })
}

/// One step from `c` towards `t` of at most `step`: `t` when within it, and the realised
/// change checked exactly (f64 of two f32), so rounding never takes it beyond the step.
fn step_from(c: f32, t: f32, step: f32) -> f32 {
    let d = t - c;
    let mut next = if d.abs() <= step {
        t
    } else {
        c + step.copysign(d)
    };
    while (next as f64 - c as f64).abs() > step as f64 {
        next = toward(next, c);
    }
    next
}

impl Actuation {
    /// No actuators (for a `static`; [`Actuation::setup`] gives it the plant's).
    pub const fn new() -> Actuation {
        Actuation {
            m: 0,
            lo: [0.0; M_MAX],
            hi: [0.0; M_MAX],
            limits: Limits::DEFAULT,
            settings: Settings::DEFAULT,
            step: 0.0,
            heartbeat_ticks: 0,
            commanded: [0.0; M_MAX],
            target: [0.0; M_MAX],
            moving: false,
            applied: 0,
            latched: None,
            last_fault: None,
            tick: 0,
            silent: 0,
            busy: false,
            since_pulse: 0,
            heard_at: 0,
            latched_at: 0,
            safe_at: 0,
            peak_force: 0.0,
            peak_step: 0.0,
            reset: ResetCause::Unknown,
        }
    }

    /// Sets up `m` actuators with bounds `lo`, `hi`, the image's `limits`, the default
    /// [`Settings`] (the ramp capped at the limit) and this boot's reset cause; every force
    /// zero. Commands nothing: the caller zeroes the bank at boot.
    pub fn setup(&mut self, lo: &[f32], hi: &[f32], limits: Limits, reset: ResetCause) {
        *self = Actuation::new();
        self.m = lo.len().min(hi.len()).min(M_MAX);
        self.lo[..self.m].copy_from_slice(&lo[..self.m]);
        self.hi[..self.m].copy_from_slice(&hi[..self.m]);
        self.limits = limits;
        self.reset = reset;
        let s = Settings {
            ramp_lbf_s: Settings::DEFAULT.ramp_lbf_s.min(limits.max_ramp_lbf_s),
            ..Settings::DEFAULT
        };
        self.set(s);
    }

    fn set(&mut self, s: Settings) {
        self.settings = s;
        self.step = (s.ramp_lbf_s as f64 * self.limits.tick_us as f64 * 1e-6) as f32;
        self.heartbeat_ticks =
            (s.heartbeat_ms as u64 * 1000).div_ceil(self.limits.tick_us.max(1) as u64) as u32;
    }

    /// The image's limits.
    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// The present settings.
    pub fn settings(&self) -> Settings {
        self.settings
    }

    /// The most one force may change in one tick (lbf).
    pub fn step(&self) -> f32 {
        self.step
    }

    /// The heartbeat timeout in ticks.
    pub fn heartbeat_ticks(&self) -> u32 {
        self.heartbeat_ticks
    }

    /// Actuators.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The commanded forces (all [`M_MAX`]; those of `m..` are zero).
    pub fn commanded(&self) -> &[f32; M_MAX] {
        &self.commanded
    }

    /// The plan the actuators move to or hold (0: none).
    pub fn applied(&self) -> u32 {
        self.applied
    }

    /// The latched fault.
    pub fn latched(&self) -> Option<Fault> {
        self.latched
    }

    /// The last fault since boot.
    pub fn last_fault(&self) -> Option<Fault> {
        self.last_fault
    }

    /// Ticks since boot.
    pub fn ticks(&self) -> u32 {
        self.tick
    }

    /// `(heard_at, latched_at, safe_at)` ticks (what `status` reports).
    pub fn times(&self) -> (u32, u32, u32) {
        (self.heard_at, self.latched_at, self.safe_at)
    }

    /// The largest |commanded force| since boot.
    pub fn peak_force(&self) -> f32 {
        self.peak_force
    }

    /// The largest change of one command in one tick since boot.
    pub fn peak_step(&self) -> f32 {
        self.peak_step
    }

    /// This boot's reset cause.
    pub fn reset(&self) -> ResetCause {
        self.reset
    }

    /// Whether a ramp is under way.
    pub fn moving(&self) -> bool {
        self.moving
    }

    fn any_force(&self) -> bool {
        self.commanded[..self.m].iter().any(|&f| f != 0.0)
    }

    /// The state; `planned` says whether a plan waits (shown only with every force zero).
    pub fn state(&self, planned: bool) -> State {
        match self.latched {
            Some(Fault::Actuator(_)) => State::Faulted,
            Some(_) => State::SafeStop,
            None if self.moving => State::Ramping,
            None if self.any_force() => State::Holding,
            None if planned => State::Planned,
            None => State::Idle,
        }
    }

    /// Whether the actuators hold plan `plan`'s forces (reached, no ramp, nothing latched).
    pub fn holds(&self, plan: u32) -> bool {
        plan != 0 && self.applied == plan && !self.moving && self.latched.is_none()
    }

    /// A request that counts as a heartbeat arrived: silence is not counted until its reply
    /// is sent ([`Actuation::replied`]).
    pub fn heard(&mut self) {
        self.busy = true;
        self.silent = 0;
        self.heard_at = self.tick;
        self.since_pulse = 0;
    }

    /// Its reply was sent.
    pub fn replied(&mut self) {
        self.busy = false;
        self.silent = 0;
        self.since_pulse = 0;
    }

    /// The request loop came back to its link.
    pub fn pulse(&mut self) {
        self.since_pulse = 0;
    }

    fn latch(&mut self, f: Fault) {
        self.latched = Some(f);
        self.last_fault = Some(f);
        self.latched_at = self.tick;
        self.safe_at = 0;
    }

    fn ramp_down(&mut self) {
        self.target = [0.0; M_MAX];
        self.moving = true;
    }

    /// Ramps every actuator to `forces` (those of `m..` ignored), arming plan `plan`.
    /// Refused: a latched fault, a force that is not finite or outside its bounds, or the
    /// plan already applied (the same target, moving or reached: nothing changes, a second
    /// `apply` never restarts a ramp).
    pub fn apply(&mut self, plan: u32, forces: &[f32; M_MAX]) -> Result<(), (Status, u32)> {
        if let Some(f) = self.latched {
            return Err((Status::Latched, f.code()));
        }
        let m = self.m;
        for j in 0..m {
            let f = forces[j];
            if !(f.is_finite() && self.lo[j] <= f && f <= self.hi[j]) {
                return Err((Status::Bounds, j as u32));
            }
        }
        if self.applied == plan && self.target[..m] == forces[..m] {
            return Err((Status::AlreadyApplied, 0));
        }
        self.target = [0.0; M_MAX];
        self.target[..m].copy_from_slice(&forces[..m]);
        self.applied = plan;
        self.moving = self.target != self.commanded;
        Ok(())
    }

    /// Every actuator holds its present force. Refused while a fault is latched (the safe
    /// action is under way).
    pub fn hold(&mut self) -> Result<(), (Status, u32)> {
        if let Some(f) = self.latched {
            return Err((Status::Latched, f.code()));
        }
        self.target = self.commanded;
        self.moving = false;
        Ok(())
    }

    /// Every actuator ramps to zero (in every state).
    pub fn release(&mut self) {
        self.applied = 0;
        self.ramp_down();
        self.moving = self.any_force();
    }

    /// Clears the latched fault (the forces stay as they are).
    pub fn clear(&mut self) {
        self.latched = None;
    }

    /// Sets the ramp rate, the heartbeat timeout and the safe action: only while every
    /// force is zero and nothing moves ([`Status::Busy`] 0), the rate in `(0, max]`
    /// ([`Status::Busy`] 1), the timeout from [`HEARTBEAT_MIN_TICKS`] ticks to
    /// [`HEARTBEAT_MAX_MS`] ([`Status::Busy`] 2).
    pub fn configure(&mut self, c: &ConfigureRequest) -> Result<(), (Status, u32)> {
        if self.moving || self.any_force() {
            return Err((Status::Busy, 0));
        }
        let r = c.ramp_lbf_s;
        if !(r.is_finite() && r > 0.0 && r <= self.limits.max_ramp_lbf_s) {
            return Err((Status::Busy, 1));
        }
        let ticks = (c.heartbeat_ms as u64 * 1000).div_ceil(self.limits.tick_us.max(1) as u64);
        if ticks < HEARTBEAT_MIN_TICKS as u64 || c.heartbeat_ms > HEARTBEAT_MAX_MS {
            return Err((Status::Busy, 2));
        }
        self.set(Settings {
            ramp_lbf_s: r,
            heartbeat_ms: c.heartbeat_ms,
            on_loss: c.on_loss,
        });
        Ok(())
    }

    /// One control tick: the watch (module docs), then every force one step towards its
    /// target, commanded on `bank`. Returns whether to feed the hardware watchdog.
    pub fn tick<B: ActuatorBank + ?Sized>(&mut self, bank: &mut B) -> bool {
        self.tick = self.tick.wrapping_add(1);
        self.since_pulse = self.since_pulse.saturating_add(1);
        if !self.busy {
            self.silent = self.silent.saturating_add(1);
        }
        let active = self.moving || self.any_force();
        if self.since_pulse > self.limits.hang_ticks && self.latched != Some(Fault::Hung) {
            self.latch(Fault::Hung);
            self.ramp_down();
            self.moving = active;
        } else if self.latched.is_none() && active && self.silent > self.heartbeat_ticks {
            self.latch(Fault::HeartbeatLost);
            match self.settings.on_loss {
                SafeAction::Hold => {
                    self.target = self.commanded;
                    self.moving = false;
                }
                SafeAction::Release => self.ramp_down(),
            }
        }
        if self.moving {
            self.step_towards_targets(bank);
        }
        if self.latched.is_some() && self.safe_at == 0 && !self.moving {
            self.safe_at = self.tick;
        }
        self.since_pulse <= self.limits.hang_ticks
            || (self.latched == Some(Fault::Hung) && self.moving)
    }

    fn step_towards_targets<B: ActuatorBank + ?Sized>(&mut self, bank: &mut B) {
        let step = self.step;
        let mut reached = true;
        for j in 0..self.m {
            let (c, t) = (self.commanded[j], self.target[j]);
            if c == t {
                continue;
            }
            let next = step_from(c, t, step).max(self.lo[j]).min(self.hi[j]);
            match bank.command(j, next) {
                Ok(()) => {
                    let moved = (next as f64 - c as f64).abs() as f32;
                    self.peak_step = self.peak_step.max(moved);
                    self.peak_force = self.peak_force.max(next.abs());
                    self.commanded[j] = next;
                }
                Err(fault) => {
                    if !matches!(self.latched, Some(Fault::Actuator(_))) {
                        self.latch(Fault::Actuator(fault.actuator));
                    }
                    self.target = [0.0; M_MAX];
                }
            }
            if self.commanded[j] != self.target[j] {
                reached = false;
            }
        }
        if reached {
            self.moving = false;
        }
    }
}

impl Default for Actuation {
    fn default() -> Self {
        Self::new()
    }
}

/// The actuation state as the request loop reaches it: directly on the desktop and in the
/// sim ([`Actuation`] itself), through a critical section in the firmware (where the control
/// tick's interrupt shares it).
pub trait Drive {
    /// Runs `f` on the actuation state, the control tick held off.
    fn with<R>(&mut self, f: impl FnOnce(&mut Actuation) -> R) -> R;
}

impl Drive for Actuation {
    fn with<R>(&mut self, f: impl FnOnce(&mut Actuation) -> R) -> R {
        f(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ActuatorFault;

    #[derive(Default)]
    struct Bank {
        f: [f32; M_MAX],
        refuse: Option<usize>,
    }
    impl ActuatorBank for Bank {
        fn command(&mut self, j: usize, force: f32) -> Result<(), ActuatorFault> {
            if Some(j) == self.refuse {
                return Err(ActuatorFault { actuator: j as u8 });
            }
            self.f[j] = force;
            Ok(())
        }
        fn zero_all(&mut self) {
            self.f = [0.0; M_MAX];
        }
    }

    fn act() -> Actuation {
        let mut a = Actuation::new();
        a.setup(
            &[-1000.0; 3],
            &[1000.0; 3],
            Limits::DEFAULT,
            ResetCause::PowerOn,
        );
        a
    }

    fn forces(v: [f32; 3]) -> [f32; M_MAX] {
        let mut f = [0.0; M_MAX];
        f[..3].copy_from_slice(&v);
        f
    }

    #[test]
    fn a_ramp_takes_exactly_its_ticks_and_never_steps_further() {
        let mut a = act();
        let mut bank = Bank::default();
        // 200 lbf/s at 1 ms: 0.2 lbf a tick; 999.9 lbf takes 5000 ticks (the last one short)
        // in exact arithmetic, 5001 in f32: above 512 lbf the f32 grid is 2^-14 lbf, a 0.2 lbf
        // step is 3276.8 of its units, and a rounded step of 3277 units (over the limit) is
        // cut to 3276, so the steps up there are 0.19995 lbf.
        assert_eq!(a.step(), 0.2);
        a.heard();
        a.apply(7, &forces([999.9, -300.0, 0.0])).unwrap();
        a.replied();
        let mut prev = [0f32; 3];
        let mut ticks = 0;
        while a.moving() {
            a.pulse();
            a.heard();
            a.replied();
            assert!(a.tick(&mut bank));
            ticks += 1;
            for j in 0..3 {
                let d = (bank.f[j] as f64 - prev[j] as f64).abs();
                assert!(d <= 0.2f32 as f64, "tick {ticks}: {d}");
                prev[j] = bank.f[j];
            }
        }
        assert_eq!(ticks, 5001);
        assert_eq!(bank.f[..3], [999.9, -300.0, 0.0]);
        assert_eq!(a.state(false), State::Holding);
        assert!(a.peak_step() <= 0.2 && a.peak_force() == 999.9);
        // The same plan again changes nothing.
        assert_eq!(
            a.apply(7, &forces([999.9, -300.0, 0.0])),
            Err((Status::AlreadyApplied, 0))
        );
    }

    #[test]
    fn silence_latches_the_safe_action_after_the_timeout() {
        for on_loss in [SafeAction::Release, SafeAction::Hold] {
            let mut a = act();
            let mut bank = Bank::default();
            a.configure(&ConfigureRequest {
                ramp_lbf_s: 1000.0,
                heartbeat_ms: 50,
                on_loss,
            })
            .unwrap();
            a.heard();
            a.apply(3, &forces([100.0, 0.0, 0.0])).unwrap();
            a.replied();
            let mut t = 0;
            while a.latched().is_none() {
                a.pulse();
                a.tick(&mut bank);
                t += 1;
            }
            // Silent for 51 ticks: latched at the 51st, 50 lbf reached (1 lbf a tick).
            assert_eq!((t, a.latched()), (51, Some(Fault::HeartbeatLost)));
            while a.times().2 == 0 {
                a.pulse();
                a.tick(&mut bank);
            }
            let (_, latched_at, safe_at) = a.times();
            match on_loss {
                // The latching tick already takes the first step down: 50 lbf in 50 ticks.
                SafeAction::Release => {
                    assert_eq!(safe_at - latched_at, 49);
                    assert_eq!(bank.f[0], 0.0);
                }
                SafeAction::Hold => {
                    assert_eq!(safe_at, latched_at);
                    assert_eq!(bank.f[0], 50.0);
                }
            }
            assert_eq!(a.state(false), State::SafeStop);
            // Latched: no apply, no hold, until cleared.
            assert_eq!(
                a.apply(4, &forces([1.0, 0.0, 0.0])),
                Err((Status::Latched, 1))
            );
            a.clear();
            assert!(a.apply(4, &forces([1.0, 0.0, 0.0])).is_ok());
        }
    }

    #[test]
    fn a_hung_loop_ramps_to_zero_then_stops_feeding() {
        let mut a = act();
        let mut bank = Bank::default();
        a.configure(&ConfigureRequest {
            ramp_lbf_s: 1000.0,
            heartbeat_ms: 60_000,
            on_loss: SafeAction::Hold,
        })
        .unwrap();
        a.apply(1, &forces([500.0, 0.0, 0.0])).unwrap();
        a.heard(); // the request that hangs: busy, never replied
        let mut fed = 0;
        for _ in 0..20_000 {
            if a.tick(&mut bank) {
                fed += 1;
            }
        }
        // Up 500 ticks (500 lbf), hung after 5000 silent ticks: latched at tick 5001, whose
        // step is the first of 500 down (safe at 5500); fed through tick 5499, while the ramp
        // is still under way, never from the tick that reaches zero on.
        assert_eq!(a.latched(), Some(Fault::Hung));
        assert_eq!(bank.f[0], 0.0);
        let (_, latched_at, safe_at) = a.times();
        assert_eq!((latched_at, safe_at), (5001, 5500));
        assert_eq!(fed, 5499);
        assert!(a.peak_step() <= 1.0);
    }

    #[test]
    fn an_actuator_that_refuses_latches_and_the_rest_ramp_ramp_down() {
        let mut a = act();
        let mut bank = Bank::default();
        a.apply(1, &forces([10.0, 20.0, 0.0])).unwrap();
        for _ in 0..20 {
            a.pulse();
            a.heard();
            a.replied();
            a.tick(&mut bank);
        }
        bank.refuse = Some(1);
        for _ in 0..200 {
            a.pulse();
            a.heard();
            a.replied();
            a.tick(&mut bank);
        }
        assert_eq!(a.latched(), Some(Fault::Actuator(1)));
        assert_eq!(a.state(false), State::Faulted);
        assert_eq!(bank.f[0], 0.0);
    }

    #[test]
    fn out_of_range_settings_and_forces_are_refused() {
        let mut a = act();
        let c = |r, h| ConfigureRequest {
            ramp_lbf_s: r,
            heartbeat_ms: h,
            on_loss: SafeAction::Release,
        };
        assert_eq!(a.configure(&c(0.0, 100)), Err((Status::Busy, 1)));
        assert_eq!(a.configure(&c(f32::NAN, 100)), Err((Status::Busy, 1)));
        assert_eq!(a.configure(&c(20_000.0, 100)), Err((Status::Busy, 1)));
        assert_eq!(a.configure(&c(100.0, 9)), Err((Status::Busy, 2)));
        assert_eq!(a.configure(&c(100.0, 60_001)), Err((Status::Busy, 2)));
        assert_eq!(
            a.apply(1, &forces([1001.0, 0.0, 0.0])),
            Err((Status::Bounds, 0))
        );
        assert_eq!(
            a.apply(1, &forces([0.0, f32::NAN, 0.0])),
            Err((Status::Bounds, 1))
        );
        a.apply(1, &forces([10.0, 0.0, 0.0])).unwrap();
        a.tick(&mut Bank::default());
        assert_eq!(a.configure(&c(100.0, 100)), Err((Status::Busy, 0)));
    }

    #[test]
    fn rounding_never_exceeds_the_step() {
        for (c, t) in [
            (999.9f32, -1000.0f32),
            (-0.1, 0.3),
            (1e-3, 700.0),
            (0.0, -1e-6),
        ] {
            let step = 0.2f32;
            let next = step_from(c, t, step);
            assert!((next as f64 - c as f64).abs() <= step as f64);
            assert!(next != c, "{c} -> {t}: no progress");
        }
        assert_eq!(toward(1.0, 0.0), f32::from_bits(1.0f32.to_bits() - 1));
        assert_eq!(toward(-1.0, 0.0), f32::from_bits((-1.0f32).to_bits() - 1));
        assert_eq!(toward(0.0, -1.0), -f32::from_bits(1));
    }
}
