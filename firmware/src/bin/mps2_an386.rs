//! The controller image for QEMU's `mps2-an386` (Cortex-M4F), run without a probe, with
//! semihosting for its console, its exit status and its file mode. See `firmware/README.md`
//! and the modes in `board::mps2`.
//!
//! Thin by design: it puts the core's [`sapo_core::controller::Controller`] in a static,
//! binds the board library (`board`) to this board's addresses and handlers, and picks the
//! mode. On the host target this is an empty program, so the workspace builds and tests
//! everywhere.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod image {
    use board::bank::RecordingBank;
    use board::counter::{self, Counter};
    use board::fault::FaultInfo;
    use board::mps2::{self, Mode};
    use board::reset::{self, Record, ResetCause};
    use board::status::{self, BootStatus, ClockSource};
    use board::{boot, console, selfcheck, semi, stack};
    use core::fmt::Write;
    use cortex_m_rt::{entry, exception};
    use sapo_core::controller::ControllerMemory;

    /// The controller's working memory: a zero-initialised static in `.bss`.
    static mut MEMORY: ControllerMemory = ControllerMemory::new();

    /// Least headroom the self-check accepts: a quarter of the stack unused at the peak.
    const MIN_HEADROOM: f64 = 0.25;

    fn fail(out: &mut semi::File, what: &str) -> ! {
        let _ = writeln!(out, "FAIL: {what}");
        semi::exit(false)
    }

    #[entry]
    fn main() -> ! {
        let guard = board::mpu::enable_guard();
        stack::paint();
        let cause = reset::from_record(reset::take(&mut Record));
        status::record(BootStatus {
            reset: cause,
            clock: ClockSource::Fixed,
            core_hz: board::uart::cmsdk::CLOCK_HZ,
        });
        let Ok(mut out) = semi::File::stdout() else {
            semi::exit(false)
        };
        let l = stack::layout();
        let _ = write!(
            out,
            "reset: {cause}; stack {:#010x}..{:#010x} ({} B) {}; ",
            l.floor,
            l.top,
            l.size(),
            if l.below_statics {
                "below the statics (flip-link)"
            } else {
                "ABOVE the statics (link with flip-link)"
            }
        );
        let _ = match guard {
            Ok((lo, hi)) => writeln!(out, "MPU no-access guard {lo:#010x}..{hi:#010x}"),
            Err(e) => writeln!(out, "{e}: NO guard"),
        };
        let protected = l.below_statics && guard.is_ok();
        let mut line = [0u8; 512];
        let mode = Mode::parse(semi::cmdline(&mut line).unwrap_or(""));
        if mode == Mode::Overflow {
            mps2::overflow(&mut out)
        }
        let Some(cp) = cortex_m::Peripherals::take() else {
            fail(&mut out, "core peripherals taken")
        };
        let mut counter = Counter::start(cp.SYST);
        let (ticks, per_tick) = counter.calibrate(1_000_000);
        let _ = writeln!(out, "counter: 2000000 loop instructions = {ticks} SysTick ticks -> {per_tick} instructions per tick");
        if mode == Mode::Hang {
            mps2::hang(&mut out, cause, &mut counter)
        }
        // A run started from the host ends at the first reset it did not ask for, rather than
        // starting over: the serial mode comes back and serves again.
        if mode != Mode::Uart && matches!(cause, ResetCause::Watchdog | ResetCause::Fault) {
            fail(&mut out, "the previous run of this image ended in a reset")
        }

        // SAFETY: `main` runs once, so this is the only reference to the static ever made.
        let mem = unsafe { &mut *core::ptr::addr_of_mut!(MEMORY) };
        let mut ctrl = match boot::controller(mem) {
            Ok(c) => c,
            Err(e) => mps2::refused(&mut out, e, mode),
        };
        mps2::describe(&ctrl, &mut out);
        let mut bank = RecordingBank::new(ctrl.plant().m());
        let ok = match mode {
            Mode::Uart => mps2::serve_uart(&mut ctrl, &mut bank, &mut counter, &mut out),
            Mode::Files { requests, replies } => mps2::serve_files(
                &mut ctrl,
                &mut bank,
                &mut counter,
                &mut out,
                requests,
                replies,
            ),
            _ => selfcheck::run(&mut ctrl, &mut bank, &mut counter, &mut out) && protected,
        };
        let (used, avail) = stack::peak();
        console::stack_line(&mut out, used, avail);
        let roomy = (avail - used) as f64 >= MIN_HEADROOM * avail as f64;
        let ok = if matches!(mode, Mode::Files { .. }) {
            ok
        } else {
            ok && roomy
        };
        let _ = writeln!(out, "{}", if ok { "PASS" } else { "FAIL" });
        semi::exit(ok)
    }

    #[exception]
    fn SysTick() {
        counter::on_systick();
    }

    /// The watchdog's first expiry (its interrupt is the NMI on `mps2-an386`): notes the
    /// cause and waits for the reset of the second expiry.
    ///
    /// # Safety
    /// Called by the core only (cortex-m-rt requires the NMI handler to be `unsafe`).
    #[exception]
    unsafe fn NonMaskableInt() {
        reset::note(&mut Record, ResetCause::Watchdog);
        if let Ok(mut out) = semi::File::stdout() {
            let _ = writeln!(
                out,
                "watchdog: expired at {} SysTick ticks; the reset follows at the next expiry",
                counter::raw_ticks()
            );
        }
        loop {
            cortex_m::asm::nop();
        }
    }

    board::hard_fault_entry!(on_hard_fault);

    /// The HardFault handler, on a fresh stack (`board::fault`): notes the cause, reports
    /// the fault (and what the `overflow` mode reached) and ends the run with failure.
    extern "C" fn on_hard_fault(sp: u32, exc_return: u32) -> ! {
        reset::note(&mut Record, ResetCause::Fault);
        let info = FaultInfo::capture(sp, exc_return);
        if let Ok(mut out) = semi::File::stdout() {
            let _ = writeln!(out, "{info}");
            mps2::overflow_report(&mut out);
        }
        semi::exit(false)
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        // No Debug formatting here: it would pull the formatting machinery into every panic
        // path. The exit status tells the host that the image failed.
        reset::note(&mut Record, ResetCause::Fault);
        semi::exit(false)
    }
}

#[cfg(not(target_os = "none"))]
fn main() {}
