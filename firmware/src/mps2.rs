//! The QEMU `mps2-an386` image's modes, chosen by its semihosting arguments (`cargo run ... --
//! ARGS`, see `firmware/README.md`):
//!
//! | arguments | mode |
//! |---|---|
//! | (none) | the self-check ([`crate::selfcheck`]) |
//! | `REQUESTS [REPLIES]` | serve every request frame in the host file, replies to `REPLIES` or as hex lines |
//! | `uart` | serve request frames on UART0 (QEMU's first `-serial`) until QEMU is stopped |
//! | `overflow` | recurse until the stack runs out: must end in the HardFault handler |
//! | `hang` | start the watchdog and stop feeding it: must be reset, and come back |
//!
//! The serving modes feed the CMSDK watchdog ([`SERVE_WATCHDOG_MS`]) through their link
//! ([`Fed`]), so a hung image resets. Each mode's working set lives in its own never-inlined
//! function, so that none sits on the stack under another.

/// Watchdog timeout of the serving modes (QEMU virtual time at `-icount shift=0`, 1 ns per
/// instruction): the NMI after this long without a feed, the reset as long again. The
/// longest request (a 2 s plan at 168 MHz, 336 M instructions) takes 0.34 s of it.
pub const SERVE_WATCHDOG_MS: u32 = 4000;
/// Watchdog timeout of the `hang` mode.
pub const HANG_WATCHDOG_MS: u32 = 20;

/// What the image was asked to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode<'a> {
    /// The self-check.
    SelfCheck,
    /// Serve on UART0.
    Uart,
    /// Serve the request frames of a host file.
    Files {
        /// The request frames.
        requests: &'a str,
        /// Where the reply frames go (else hex lines on the console).
        replies: Option<&'a str>,
    },
    /// Overflow the stack on purpose.
    Overflow,
    /// Stop feeding the watchdog.
    Hang,
}

impl<'a> Mode<'a> {
    /// The mode of a semihosting command line (its first word is the program).
    pub fn parse(cmdline: &'a str) -> Mode<'a> {
        let mut words = cmdline.split(' ').filter(|w| !w.is_empty()).skip(1);
        match words.next() {
            None => Mode::SelfCheck,
            Some("uart") => Mode::Uart,
            Some("overflow") => Mode::Overflow,
            Some("hang") => Mode::Hang,
            Some(requests) => Mode::Files {
                requests,
                replies: words.next(),
            },
        }
    }
}

#[cfg(target_os = "none")]
pub use target::*;

#[cfg(target_os = "none")]
mod target {
    use super::{Mode, HANG_WATCHDOG_MS, SERVE_WATCHDOG_MS};
    use crate::bank::RecordingBank;
    use crate::boot::{self, BootError};
    use crate::console::report_any;
    use crate::counter::Counter;
    use crate::link::{SemiLink, Sink};
    use crate::regs::Mmio;
    use crate::reset::ResetCause;
    use crate::semi::{self, File};
    use crate::uart::{cmsdk, CmsdkUart, UartError, BAUD};
    use crate::watchdog::{self, CmsdkWatchdog, Fed, Watchdog};
    use crate::{model, stack};
    use core::fmt::Write;
    use core::sync::atomic::{AtomicU32, Ordering};
    use sapo_core::controller::{ActuatorBank, Controller, Link, Stats};
    use sapo_core::wire::msg::Reply;

    /// The console callback of the link loop, as one type for both modes (one copy of
    /// `Controller::poll` in flash).
    type OnReply<'a> = dyn FnMut(&Reply, Stats, &mut RecordingBank) + 'a;

    /// UART0 of the board (CMSDK APB UART, QEMU's first `-serial`) at [`BAUD`].
    pub fn uart0() -> Result<CmsdkUart<Mmio>, UartError> {
        // SAFETY: UART0's register block on mps2-an386; only this image drives it.
        let regs = unsafe { Mmio::new(cmsdk::UART0_BASE) };
        CmsdkUart::new(regs, cmsdk::CLOCK_HZ, BAUD)
    }

    /// The board's CMSDK watchdog (not started).
    pub fn watchdog() -> CmsdkWatchdog<Mmio> {
        // SAFETY: the watchdog's register block on mps2-an386; only this image drives it.
        let regs = unsafe { Mmio::new(watchdog::cmsdk::BASE) };
        CmsdkWatchdog::new(regs, watchdog::cmsdk::CLOCK_HZ)
    }

    /// Starts `wd` for a serving mode and says so.
    fn start_watchdog(wd: &mut impl Watchdog, out: &mut File) -> bool {
        match wd.start(SERVE_WATCHDOG_MS) {
            Ok(t) => {
                let _ = writeln!(
                    out,
                    "watchdog: CMSDK APB watchdog at {:#010x}, fed by the link loop; NMI after {t} ms without a feed, reset {t} ms later",
                    watchdog::cmsdk::BASE
                );
                true
            }
            Err(e) => {
                let _ = writeln!(out, "{e}");
                false
            }
        }
    }

    /// The model's and the plant's lines.
    #[inline(never)]
    pub fn describe(ctrl: &Controller<'_>, out: &mut File) {
        let plant = ctrl.plant();
        let info = ctrl.info(0);
        match ctrl.qnet() {
            Some(q) => {
                let (h1, h2) = q.hidden();
                let _ = writeln!(
                    out,
                    "model: n = {}, m = {}, Q-network (int8 weights, int16 activations) {} -> {h1} -> {h2} -> 1 ({} B weights, {} B surrogate)",
                    plant.n(),
                    plant.m(),
                    q.in_dim(),
                    model::weights().len(),
                    model::surrogate().len()
                );
            }
            None => {
                let _ = writeln!(
                    out,
                    "model: n = {}, m = {}, no weights: greedy",
                    plant.n(),
                    plant.m()
                );
            }
        }
        let _ = writeln!(
            out,
            "plant {:016x}, weights {:016x} bound to plant {:016x}",
            info.plant, info.weights, info.weights_plant
        );
    }

    /// The image without a controller: every actuator at zero; over UART0 every request is
    /// answered `NoModel` (fed watchdog), otherwise the run fails.
    pub fn refused(out: &mut File, e: BootError, mode: Mode<'_>) -> ! {
        let mut bank = RecordingBank::new(sapo_core::M_MAX);
        bank.zero_all();
        let _ = writeln!(out, "{e}");
        let _ = writeln!(out, "refused: no controller, every actuator at zero force");
        if mode == Mode::Uart {
            let Ok(mut uart) = uart0() else {
                let _ = writeln!(out, "FAIL: UART0");
                semi::exit(false)
            };
            let mut wd = watchdog();
            if start_watchdog(&mut wd, out) {
                boot::refuse_forever(&mut Fed::new(&mut uart, &mut wd), &mut bank)
            }
        }
        let _ = writeln!(out, "FAIL: model");
        semi::exit(false)
    }

    /// Serves request frames on UART0 until QEMU is stopped (the host ends the run).
    #[inline(never)]
    pub fn serve_uart(
        ctrl: &mut Controller<'_>,
        bank: &mut RecordingBank,
        counter: &mut Counter,
        out: &mut File,
    ) -> bool {
        let Ok(mut uart) = uart0() else {
            let _ = writeln!(out, "UART0: baud rate not reachable");
            return false;
        };
        let mut wd = watchdog();
        if !start_watchdog(&mut wd, out) {
            return false;
        }
        let _ = writeln!(
            out,
            "link: UART0 (CMSDK APB UART at {:#010x}), {} baud, serving",
            cmsdk::UART0_BASE,
            BAUD
        );
        let mut console = match File::stdout() {
            Ok(f) => f,
            Err(_) => return false,
        };
        loop {
            // Through `dyn Link`: one copy of the link loop for both modes.
            let mut fed = Fed::new(&mut uart, &mut wd);
            let link: &mut dyn Link = &mut fed;
            let mut cb = |reply: &Reply, st: Stats, bank: &mut RecordingBank| {
                report_any(&mut console, reply, st, bank);
                let (used, avail) = stack::peak();
                crate::console::stack_line(&mut console, used, avail);
            };
            let r = ctrl.poll(link, bank, counter, &mut cb as &mut OnReply);
            if r.is_err() {
                let _ = writeln!(out, "link write failed");
                bank.zero_all();
            }
        }
    }

    /// Serves every request frame of the host file `requests`; the reply frames go to
    /// `replies` (binary) or the console (hex lines).
    #[inline(never)]
    pub fn serve_files(
        ctrl: &mut Controller<'_>,
        bank: &mut RecordingBank,
        counter: &mut Counter,
        out: &mut File,
        requests: &str,
        replies: Option<&str>,
    ) -> bool {
        let Ok(input) = File::open_read(requests) else {
            let _ = writeln!(out, "cannot open {requests}");
            return false;
        };
        let sink = match replies {
            Some(p) => match File::create(p) {
                Ok(f) => Sink::File(f),
                Err(_) => {
                    let _ = writeln!(out, "cannot create {p}");
                    return false;
                }
            },
            None => match File::stdout() {
                Ok(f) => Sink::Hex(f),
                Err(_) => return false,
            },
        };
        let mut wd = watchdog();
        if !start_watchdog(&mut wd, out) {
            return false;
        }
        let mut link = SemiLink::new(input, sink);
        sapo_core::profile::reset();
        let mut console = match File::stdout() {
            Ok(f) => f,
            Err(_) => return false,
        };
        let mut cb = |reply: &Reply, st: Stats, bank: &mut RecordingBank| {
            report_any(&mut console, reply, st, bank)
        };
        let mut fed = Fed::new(&mut link, &mut wd);
        let r = ctrl.poll(
            &mut fed as &mut dyn Link,
            bank,
            counter,
            &mut cb as &mut OnReply,
        );
        match r {
            Ok(n) => {
                let _ = writeln!(out, "served {n} requests ({} bytes in)", link.read);
                true
            }
            Err(_) => {
                let _ = writeln!(out, "link write failed");
                false
            }
        }
    }

    /// The `hang` mode: after a watchdog reset, says so and ends the run with success;
    /// otherwise starts the watchdog and never feeds it (the NMI handler notes the cause and
    /// waits for the reset).
    pub fn hang(out: &mut File, cause: ResetCause, counter: &mut Counter) -> ! {
        if cause == ResetCause::Watchdog {
            let _ = writeln!(out, "hang: back after a watchdog reset");
            semi::exit(true)
        }
        let mut wd = watchdog();
        match wd.start(HANG_WATCHDOG_MS) {
            Ok(t) => {
                let _ = writeln!(
                    out,
                    "hang: watchdog started ({t} ms) at {} instructions; feeding stops",
                    counter.instructions()
                );
            }
            Err(e) => {
                let _ = writeln!(out, "FAIL: {e}");
                semi::exit(false)
            }
        }
        loop {
            cortex_m::asm::nop();
        }
    }

    /// What the `overflow` mode left for the HardFault handler: the depth reached and a
    /// checksum of the statics before it started.
    #[repr(C)]
    struct Probe {
        depth: AtomicU32,
        sum: AtomicU32,
        armed: AtomicU32,
    }
    static PROBE: Probe = Probe {
        depth: AtomicU32::new(0),
        sum: AtomicU32::new(0),
        armed: AtomicU32::new(0),
    };
    /// Bytes of one recursion frame's buffer.
    const FRAME_WORDS: usize = 64;

    /// A checksum (FNV-1a over words) of every static above the stack (the controller's
    /// memory included), leaving out the probe's own words; `None` when the stack is not
    /// below the statics.
    fn statics_sum() -> Option<u32> {
        let l = stack::layout();
        if !l.below_statics {
            return None;
        }
        extern "C" {
            // The end of the RAM region as linked (cortex-m-rt's `link.x`): with flip-link
            // the statics end there.
            static mut _ram_end: u32;
        }
        let end = core::ptr::addr_of_mut!(_ram_end) as usize;
        let probe = core::ptr::addr_of!(PROBE) as usize;
        let skip = probe..probe + core::mem::size_of::<Probe>();
        let mut h = 0x811C_9DC5u32;
        let mut p = l.top;
        while p + 4 <= end {
            if !skip.contains(&p) {
                // SAFETY: a word of the statics, read without a Rust reference to it.
                let w = unsafe { core::ptr::read_volatile(p as *const u32) };
                h = (h ^ w).wrapping_mul(0x0100_0193);
            }
            p += 4;
        }
        Some(h)
    }

    /// The `overflow` mode: recurses with a 256-byte frame until the stack runs out.
    pub fn overflow(out: &mut File) -> ! {
        let l = stack::layout();
        let _ = writeln!(
            out,
            "overflow: recursing with {} B frames through the {} B stack ({:#010x}..{:#010x})",
            4 * FRAME_WORDS,
            l.size(),
            l.floor,
            l.top
        );
        let Some(sum) = statics_sum() else {
            let _ = writeln!(
                out,
                "FAIL: the stack is above the statics: an overflow would overwrite them"
            );
            semi::exit(false)
        };
        PROBE.sum.store(sum, Ordering::SeqCst);
        PROBE.armed.store(1, Ordering::SeqCst);
        let r = recurse(0);
        let _ = writeln!(out, "FAIL: the recursion returned ({r})");
        semi::exit(false)
    }

    /// Recurses for ever (until the stack runs out: the point of the mode).
    #[inline(never)]
    #[allow(unconditional_recursion)]
    fn recurse(depth: u32) -> u32 {
        let mut frame = [depth; FRAME_WORDS];
        core::hint::black_box(&mut frame);
        PROBE.depth.store(depth, Ordering::Relaxed);
        let below = recurse(depth.wrapping_add(1));
        below.wrapping_add(frame[depth as usize % FRAME_WORDS])
    }

    /// For the HardFault handler: what the `overflow` mode reached and whether the statics
    /// are as they were (nothing when the mode did not run).
    pub fn overflow_report(out: &mut File) {
        if PROBE.armed.load(Ordering::SeqCst) == 0 {
            return;
        }
        let depth = PROBE.depth.load(Ordering::SeqCst);
        let before = PROBE.sum.load(Ordering::SeqCst);
        let now = statics_sum();
        let _ = writeln!(
            out,
            "overflow: {} frames deep ({} B buffers, {} B stack); statics {} (checksum {before:#010x} before, {:#010x} after)",
            depth + 1,
            4 * FRAME_WORDS,
            stack::layout().size(),
            if now == Some(before) { "intact" } else { "CHANGED" },
            now.unwrap_or(0)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_from_the_command_line() {
        assert_eq!(Mode::parse(""), Mode::SelfCheck);
        assert_eq!(Mode::parse("/path/to/elf"), Mode::SelfCheck);
        assert_eq!(Mode::parse("firmware uart"), Mode::Uart);
        assert_eq!(Mode::parse("firmware overflow"), Mode::Overflow);
        assert_eq!(Mode::parse("firmware  hang"), Mode::Hang);
        assert_eq!(
            Mode::parse("firmware /tmp/r.bin"),
            Mode::Files {
                requests: "/tmp/r.bin",
                replies: None
            }
        );
        assert_eq!(
            Mode::parse("firmware /tmp/r.bin /tmp/out.bin"),
            Mode::Files {
                requests: "/tmp/r.bin",
                replies: Some("/tmp/out.bin")
            }
        );
    }
}
