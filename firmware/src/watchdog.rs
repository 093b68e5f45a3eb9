//! The hardware watchdogs behind one small trait ([`Watchdog`]: `start(timeout)`, `feed()`),
//! and [`Fed`], the link adaptor through which the image's request loops feed them.
//!
//! - [`CmsdkWatchdog`]: the Arm CMSDK APB watchdog (ARM DDI 0479, "APB watchdog"), on QEMU's
//!   `mps2-an386` at [`cmsdk::BASE`], clocked at 25 MHz. It counts `LOAD` down; at zero it
//!   raises its interrupt (wired to the NMI on `mps2-an386`) and reloads; at zero again with
//!   the interrupt still set it resets the system. So [`Watchdog::start`] with `timeout`
//!   sets `LOAD` to one timeout: the image is stopped by the NMI (the image's handler notes
//!   [`crate::ResetCause::Watchdog`] and waits) after `timeout` without a feed, and the chip
//!   resets one `timeout` later. QEMU models both expiries and the reset.
//! - [`Iwdg`]: the STM32F4's independent watchdog (RM0090, section 19), clocked by the LSI,
//!   nominally 32 kHz but 17-47 kHz over parts and temperature (datasheet): the reload is
//!   computed for the fastest LSI, so the chip resets no sooner than `timeout` without a feed
//!   (and up to 2.8 times later with the slowest). Once started it cannot be stopped. QEMU's
//!   `netduinoplus2` does not model it (writes are ignored), so its register sequence is
//!   tested here on the simulated registers only.
//!
//! The controller's request loop feeds through [`Fed`]: every time it comes back to read its
//! link, i.e. between requests, so the timeout must exceed the longest request (a plan with
//! the search, up to the controller's 2 s budget). A loop that hangs, or a request that runs
//! away, stops feeding and the chip resets.

use crate::regs::{wait_for, Regs};
use core::fmt;
use sapo_core::controller::{Link, LinkError};

/// A hardware watchdog.
pub trait Watchdog {
    /// Starts (or restarts with a new timeout) the watchdog: unless [`Watchdog::feed`] is
    /// called at least every `timeout_ms`, the chip resets. Returns the timeout actually set
    /// (ms, after rounding to the hardware's steps; never shorter than asked).
    fn start(&mut self, timeout_ms: u32) -> Result<u32, WatchdogError>;
    /// Restarts the countdown.
    fn feed(&mut self);
}

/// Why a watchdog could not be started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum WatchdogError {
    /// The timeout (ms) is zero or beyond what the hardware can count.
    Range(u32),
    /// The watchdog did not take its new settings (an update flag stayed set).
    Busy,
}

impl fmt::Display for WatchdogError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WatchdogError::Range(ms) => write!(f, "watchdog: a {ms} ms timeout is out of range"),
            WatchdogError::Busy => f.write_str("watchdog: the settings did not take"),
        }
    }
}

/// Registers and bits of the CMSDK APB watchdog.
pub mod cmsdk {
    /// The watchdog of `mps2-an386`.
    pub const BASE: usize = 0x4000_8000;
    /// Its clock (WDOGCLK, the board's 25 MHz).
    pub const CLOCK_HZ: u32 = 25_000_000;
    /// Reload value; writing it restarts the count.
    pub const LOAD: usize = 0x000;
    /// The current count (read only).
    pub const VALUE: usize = 0x004;
    /// `INTEN` (bit 0: the counter and its interrupt), `RESEN` (bit 1: the reset output).
    pub const CONTROL: usize = 0x008;
    /// Any write clears the interrupt and reloads the counter (the feed).
    pub const INTCLR: usize = 0x00C;
    /// Raw interrupt status (bit 0: the first expiry happened).
    pub const RIS: usize = 0x010;
    /// Write [`UNLOCK`] to enable writes to the other registers, anything else to lock them.
    pub const LOCK: usize = 0xC00;
    /// The key of [`LOCK`].
    pub const UNLOCK: u32 = 0x1ACC_E551;
    /// `CONTROL`: count and raise the interrupt.
    pub const INTEN: u32 = 1 << 0;
    /// `CONTROL`: reset on the second expiry.
    pub const RESEN: u32 = 1 << 1;
}

/// The CMSDK APB watchdog (see the module docs for its two expiries).
#[derive(Debug)]
pub struct CmsdkWatchdog<R> {
    regs: R,
    clock_hz: u32,
}

impl<R: Regs> CmsdkWatchdog<R> {
    /// The watchdog behind `regs`, counting at `clock_hz`. Touches no register.
    pub fn new(regs: R, clock_hz: u32) -> Self {
        CmsdkWatchdog { regs, clock_hz }
    }
}

impl<R: Regs> Watchdog for CmsdkWatchdog<R> {
    fn start(&mut self, timeout_ms: u32) -> Result<u32, WatchdogError> {
        let ticks = self.clock_hz as u64 * timeout_ms as u64 / 1000;
        if ticks == 0 || ticks > u32::MAX as u64 {
            return Err(WatchdogError::Range(timeout_ms));
        }
        let r = &mut self.regs;
        r.write(cmsdk::LOCK, cmsdk::UNLOCK);
        r.write(cmsdk::LOAD, ticks as u32);
        r.write(cmsdk::INTCLR, 1);
        r.write(cmsdk::CONTROL, cmsdk::INTEN | cmsdk::RESEN);
        r.write(cmsdk::LOCK, 0);
        Ok(timeout_ms)
    }

    fn feed(&mut self) {
        let r = &mut self.regs;
        r.write(cmsdk::LOCK, cmsdk::UNLOCK);
        r.write(cmsdk::INTCLR, 1);
        r.write(cmsdk::LOCK, 0);
    }
}

/// Registers, keys and bits of the STM32F4 independent watchdog.
pub mod iwdg {
    /// The IWDG's base.
    pub const BASE: usize = 0x4000_3000;
    /// Key register.
    pub const KR: usize = 0x00;
    /// Prescaler register (0..=6: divide the LSI by 4, 8, ..., 256).
    pub const PR: usize = 0x04;
    /// Reload register (12 bits).
    pub const RLR: usize = 0x08;
    /// Status: `PVU` (bit 0), `RVU` (bit 1), an update of `PR` / `RLR` in progress.
    pub const SR: usize = 0x0C;
    /// `KR`: start the watchdog (and the LSI).
    pub const KEY_START: u32 = 0xCCCC;
    /// `KR`: enable writes to `PR` and `RLR`.
    pub const KEY_ACCESS: u32 = 0x5555;
    /// `KR`: reload the counter (the feed).
    pub const KEY_FEED: u32 = 0xAAAA;
    /// The fastest LSI (datasheet: 17-47 kHz), for a timeout that is never shorter.
    pub const LSI_MAX_HZ: u32 = 47_000;
    /// Largest reload + 1.
    pub const RELOAD_STEPS: u32 = 4096;
    /// Polls of `SR` before the update counts as failed (an update takes 5 LSI cycles, at
    /// most 300 us; a poll is several cycles of a core at >= 16 MHz).
    pub const SPIN_LIMIT: u32 = 1 << 16;
}

/// The STM32F4 independent watchdog.
#[derive(Debug)]
pub struct Iwdg<R> {
    regs: R,
}

impl<R: Regs> Iwdg<R> {
    /// The watchdog behind `regs`. Touches no register.
    pub fn new(regs: R) -> Self {
        Iwdg { regs }
    }

    /// `(PR, RLR, timeout ms)` for `timeout_ms`: the smallest prescaler whose count reaches
    /// it at [`iwdg::LSI_MAX_HZ`], rounded up.
    pub fn settings(timeout_ms: u32) -> Result<(u32, u32, u32), WatchdogError> {
        if timeout_ms == 0 {
            return Err(WatchdogError::Range(timeout_ms));
        }
        for pr in 0..=6u32 {
            let div = 4u64 << pr;
            // LSI cycles in the timeout, in prescaled steps, rounded up.
            let cycles = iwdg::LSI_MAX_HZ as u64 * timeout_ms as u64;
            let steps = cycles.div_ceil(div * 1000);
            if steps <= iwdg::RELOAD_STEPS as u64 {
                let steps = steps.max(1);
                let ms = (steps * div * 1000).div_ceil(iwdg::LSI_MAX_HZ as u64);
                return Ok((pr, steps as u32 - 1, ms as u32));
            }
        }
        Err(WatchdogError::Range(timeout_ms))
    }
}

impl<R: Regs> Watchdog for Iwdg<R> {
    fn start(&mut self, timeout_ms: u32) -> Result<u32, WatchdogError> {
        let (pr, rlr, ms) = Self::settings(timeout_ms)?;
        let r = &mut self.regs;
        // RM0090 19.3.2: start first (the LSI with it), then unlock PR/RLR, set them, wait for
        // the update flags to clear, and reload with the new value.
        r.write(iwdg::KR, iwdg::KEY_START);
        r.write(iwdg::KR, iwdg::KEY_ACCESS);
        r.write(iwdg::PR, pr);
        r.write(iwdg::RLR, rlr);
        let ok = wait_for(|| r.read(iwdg::SR) & 0b11 == 0, iwdg::SPIN_LIMIT);
        r.write(iwdg::KR, iwdg::KEY_FEED);
        if ok {
            Ok(ms)
        } else {
            Err(WatchdogError::Busy)
        }
    }

    fn feed(&mut self) {
        self.regs.write(iwdg::KR, iwdg::KEY_FEED);
    }
}

/// A [`Link`] that feeds a [`Watchdog`] every time the controller reads it (between
/// requests): the request loop shows it is alive by coming back to its link.
#[derive(Debug)]
pub struct Fed<'a, L: ?Sized, W: ?Sized> {
    link: &'a mut L,
    watchdog: &'a mut W,
}

impl<'a, L: Link + ?Sized, W: Watchdog + ?Sized> Fed<'a, L, W> {
    /// `link`, feeding `watchdog` on every read.
    pub fn new(link: &'a mut L, watchdog: &'a mut W) -> Self {
        Fed { link, watchdog }
    }
}

impl<L: Link + ?Sized, W: Watchdog + ?Sized> Link for Fed<'_, L, W> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        self.watchdog.feed();
        self.link.read(buf)
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.link.write(bytes)
    }
}

#[cfg(test)]
mod tests {
    // `drop(wd)` marks where a driver's borrow of the simulated registers ends.
    #![allow(clippy::unwrap_used, clippy::drop_non_drop)]
    use super::*;
    use crate::regs::sim::{Access, Mem, Sim};
    use std::vec;
    use std::vec::Vec;

    #[test]
    fn cmsdk_start_unlocks_loads_enables_the_reset_and_locks() {
        let mut sim = Sim::new(|_, _| {});
        let mut wd = CmsdkWatchdog::new(&mut sim, cmsdk::CLOCK_HZ);
        assert_eq!(wd.start(20), Ok(20));
        drop(wd);
        assert_eq!(
            sim.writes,
            vec![
                (cmsdk::LOCK, cmsdk::UNLOCK),
                (cmsdk::LOAD, 500_000), // 20 ms at 25 MHz
                (cmsdk::INTCLR, 1),
                (cmsdk::CONTROL, 0b11),
                (cmsdk::LOCK, 0),
            ]
        );
        let mut sim = Sim::new(|_, _| {});
        let mut wd = CmsdkWatchdog::new(&mut sim, cmsdk::CLOCK_HZ);
        wd.feed();
        assert_eq!(wd.start(0), Err(WatchdogError::Range(0)));
        // 2^32 ticks at 25 MHz is 171.799 s.
        assert_eq!(wd.start(171_799), Err(WatchdogError::Range(171_799)));
        assert_eq!(wd.start(171_798), Ok(171_798));
        drop(wd);
        assert_eq!(
            &sim.writes[..3],
            &[
                (cmsdk::LOCK, cmsdk::UNLOCK),
                (cmsdk::INTCLR, 1),
                (cmsdk::LOCK, 0)
            ],
            "a feed clears the interrupt (reloads) between unlock and lock"
        );
    }

    /// A CMSDK watchdog model (its lock, and two expiries of `LOAD` ticks each: the first
    /// sets RIS, the second counts a reset in a spare word), ticking once per access.
    #[test]
    fn cmsdk_model_resets_only_when_feeds_stop() {
        const RESETS: usize = 0x800 / 4;
        let (mut count, mut locked) = (0u32, true);
        let mut sim = Sim::new(move |m: &mut Mem, a| {
            match a {
                Access::Write(o, v) if o == cmsdk::LOCK => locked = v != cmsdk::UNLOCK,
                Access::Write(o, _) if locked => panic!("write to {o:#x} while locked"),
                Access::Write(o, v) if o == cmsdk::LOAD => count = v,
                Access::Write(o, _) if o == cmsdk::INTCLR => {
                    m[cmsdk::RIS / 4] = 0;
                    count = m[cmsdk::LOAD / 4];
                }
                _ => {}
            }
            if m[cmsdk::CONTROL / 4] & cmsdk::INTEN != 0 {
                count -= 1;
                if count == 0 {
                    if m[cmsdk::RIS / 4] != 0 && m[cmsdk::CONTROL / 4] & cmsdk::RESEN != 0 {
                        m[RESETS] += 1;
                    }
                    m[cmsdk::RIS / 4] = 1;
                    count = m[cmsdk::LOAD / 4];
                }
            }
        });
        let mut wd = CmsdkWatchdog::new(&mut sim, 1000); // one tick per ms
        wd.start(10).unwrap();
        for _ in 0..100 {
            wd.feed(); // 3 ticks a feed, well inside 10
        }
        drop(wd);
        assert_eq!((sim.mem[cmsdk::RIS / 4], sim.mem[RESETS]), (0, 0));
        let poll = |sim: &mut Sim<_>, k| {
            for _ in 0..k {
                let _ = (&mut *sim).read(cmsdk::VALUE);
            }
        };
        poll(&mut sim, 10);
        assert_eq!(
            (sim.mem[cmsdk::RIS / 4], sim.mem[RESETS]),
            (1, 0),
            "the NMI"
        );
        poll(&mut sim, 10);
        assert_eq!(sim.mem[RESETS], 1, "the reset, one timeout later");
    }

    #[test]
    fn iwdg_settings_never_undercut_the_timeout() {
        // 4 s: /64 (1.36 ms steps at 47 kHz): 2938 steps, 4000.7 ms.
        assert_eq!(Iwdg::<Mmio0>::settings(4000), Ok((4, 2937, 4001)));
        // The largest: /256, 4096 steps at 47 kHz = 22.31 s.
        assert_eq!(Iwdg::<Mmio0>::settings(22_310), Ok((6, 4095, 22_311)));
        assert_eq!(
            Iwdg::<Mmio0>::settings(22_311),
            Err(WatchdogError::Range(22_311))
        );
        assert_eq!(Iwdg::<Mmio0>::settings(0), Err(WatchdogError::Range(0)));
        for ms in [1, 2, 5, 12, 100, 999, 1000, 4000, 8191, 20_000] {
            let (pr, rlr, got) = Iwdg::<Mmio0>::settings(ms).unwrap();
            assert!(pr <= 6 && rlr <= 4095, "{ms}: {pr} {rlr}");
            let at_max = (rlr as f64 + 1.0) * (4u32 << pr) as f64 / 47.0; // ms at 47 kHz
            assert!(at_max >= ms as f64 - 1e-9, "{ms} ms: {at_max}");
            assert!(
                got >= ms && (got as f64) < at_max + 1.0,
                "{ms}: {got} {at_max}"
            );
            // The smallest prescaler that reaches it (finest steps).
            if pr > 0 {
                assert!((4096.0 * (4u32 << (pr - 1)) as f64 / 47.0) < ms as f64);
            }
        }
    }

    /// A register type for calling the associated function.
    struct Mmio0;
    impl Regs for Mmio0 {
        fn read(&mut self, _: usize) -> u32 {
            0
        }
        fn write(&mut self, _: usize, _: u32) {}
    }

    #[test]
    fn iwdg_start_follows_the_reference_sequence() {
        // SR shows an update in progress for three reads, as the LSI domain catches up.
        let mut busy = 3;
        let mut sim = Sim::new(|m: &mut Mem, a| {
            if let Access::Write(o, _) = a {
                if o == iwdg::PR || o == iwdg::RLR {
                    m[iwdg::SR / 4] = 0b11;
                }
            }
            if a == Access::Read(iwdg::SR) {
                busy -= 1;
                if busy == 0 {
                    m[iwdg::SR / 4] = 0;
                }
            }
        });
        let mut wd = Iwdg::new(&mut sim);
        assert_eq!(wd.start(4000), Ok(4001));
        wd.feed();
        drop(wd);
        assert_eq!(
            sim.writes,
            vec![
                (iwdg::KR, 0xCCCC),
                (iwdg::KR, 0x5555),
                (iwdg::PR, 4),
                (iwdg::RLR, 2937),
                (iwdg::KR, 0xAAAA),
                (iwdg::KR, 0xAAAA),
            ]
        );
        assert_eq!(sim.reads, vec![iwdg::SR; 4], "three busy reads, then clear");
        // An update that never completes is reported, after a bounded wait, and the counter
        // is still reloaded (it was started).
        let mut stuck = Sim::new(|m: &mut Mem, _| m[iwdg::SR / 4] = 0b01);
        let mut wd = Iwdg::new(&mut stuck);
        assert_eq!(wd.start(100), Err(WatchdogError::Busy));
        drop(wd);
        assert_eq!(stuck.reads.len() as u32, iwdg::SPIN_LIMIT);
        assert_eq!(stuck.writes.last(), Some(&(iwdg::KR, iwdg::KEY_FEED)));
    }

    #[test]
    fn the_link_feeds_on_every_read_only() {
        struct Count(u32);
        impl Watchdog for Count {
            fn start(&mut self, t: u32) -> Result<u32, WatchdogError> {
                Ok(t)
            }
            fn feed(&mut self) {
                self.0 += 1;
            }
        }
        struct Bytes(Vec<u8>, Vec<u8>);
        impl Link for Bytes {
            fn read(&mut self, buf: &mut [u8]) -> usize {
                let n = self.0.len().min(buf.len());
                buf[..n].copy_from_slice(&self.0[..n]);
                self.0.drain(..n);
                n
            }
            fn write(&mut self, b: &[u8]) -> Result<(), LinkError> {
                self.1.extend_from_slice(b);
                Ok(())
            }
        }
        let mut link = Bytes(vec![1, 2, 3], Vec::new());
        let mut wd = Count(0);
        let mut fed = Fed::new(&mut link, &mut wd);
        let mut buf = [0u8; 2];
        assert_eq!(fed.read(&mut buf), 2);
        assert_eq!(fed.read(&mut buf), 1);
        fed.write(&[9]).unwrap();
        assert_eq!(fed.read(&mut buf), 0);
        drop(fed);
        assert_eq!(wd.0, 3);
        assert_eq!(link.1, vec![9]);
    }
}
