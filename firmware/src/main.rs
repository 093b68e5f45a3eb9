//! The actuator controller image for a Cortex-M4F (`thumbv7em-none-eabihf`), run without a
//! probe in QEMU's `mps2-an386`. See `firmware/README.md`.
//!
//! Thin by design: it parses the model built into flash, puts the core's
//! [`sapo_core::controller::Controller`] in a static and binds its traits to this board
//! (semihosting file link, recording actuator bank, SysTick clock). Everything that decides
//! anything is in `sapo-core`, shared with the desktop sim and the tests.
//!
//! - `cargo run -p firmware --profile firmware --target thumbv7em-none-eabihf` (no arguments): a
//!   self-check (DSP kernel against the portable one, then episodes on a built-in gap) that
//!   prints instructions per episode and the peak stack; exits 0 when everything passed.
//! - `... -- REQUESTS [REPLIES]`: serves every plan-request frame in the host file
//!   `REQUESTS` and writes the reply frames to `REPLIES` (binary) or, without it, as hex lines.
//!
//! On the host target this is an empty program, so the workspace builds and tests everywhere.
#![cfg_attr(target_os = "none", no_std, no_main)]

#[cfg(target_os = "none")]
mod bank;
#[cfg(target_os = "none")]
mod boot;
#[cfg(target_os = "none")]
mod counter;
#[cfg(all(target_os = "none", not(feature = "stm32f407")))]
mod link;
#[cfg(target_os = "none")]
mod model;
#[cfg(all(target_os = "none", not(feature = "stm32f407")))]
mod semi;
#[cfg(all(target_os = "none", not(feature = "stm32f407")))]
mod stack;

/// The STM32F407 image: no semihosting (a board without a debugger would halt on the first
/// `BKPT`), the PLL at 168 MHz, the controller link on USART2 (PA2 TX, PA3 RX, 115200 8N1).
/// A model that fails its boot checks leaves every actuator at zero and answers every
/// request `NoModel`; a panic or a HardFault resets the chip (the drive outputs reset too).
#[cfg(all(target_os = "none", feature = "stm32f407"))]
mod app {
    use crate::bank::RecordingBank;
    use crate::boot;
    use crate::counter::Counter;
    use board::uart::{stm32, Mmio, Stm32Usart, BAUD};
    use cortex_m_rt::{entry, exception, ExceptionFrame};
    use sapo_core::controller::{ActuatorBank, ControllerMemory};

    static mut MEMORY: ControllerMemory = ControllerMemory::new();

    #[entry]
    fn main() -> ! {
        // SAFETY: the RCC, flash interface, GPIOA and USART2 register blocks of the
        // STM32F407 (RM0090, section 2.3); only this image drives them.
        let (mut rcc, mut flash, mut gpioa) = unsafe {
            (
                Mmio::new(stm32::RCC_BASE),
                Mmio::new(stm32::FLASH_BASE),
                Mmio::new(stm32::GPIOA_BASE),
            )
        };
        // On a PLL timeout the chip runs on the HSI; the baud rate follows the clock it has.
        let pclk = match stm32::clocks_168mhz(&mut rcc, &mut flash) {
            Ok(()) => stm32::PCLK1_HZ,
            Err(_) => stm32::HSI_HZ,
        };
        stm32::usart2_pins(&mut rcc, &mut gpioa);
        // SAFETY: as above.
        let regs = unsafe { Mmio::new(stm32::USART2_BASE) };
        let Ok(mut uart) = Stm32Usart::new(regs, pclk, BAUD) else {
            cortex_m::peripheral::SCB::sys_reset()
        };
        let Some(cp) = cortex_m::Peripherals::take() else {
            cortex_m::peripheral::SCB::sys_reset()
        };
        let mut counter = Counter::start(cp.SYST);
        counter.calibrate(1000);
        // SAFETY: `main` runs once, so this is the only reference to the static ever made.
        let mem = unsafe { &mut *core::ptr::addr_of_mut!(MEMORY) };
        let mut ctrl = match boot::controller(mem) {
            Ok(c) => c,
            Err(_) => {
                let mut bank = RecordingBank::new(sapo_core::M_MAX);
                boot::refuse_forever(&mut uart, &mut bank)
            }
        };
        let mut bank = RecordingBank::new(ctrl.plant().m());
        bank.zero_all();
        loop {
            if ctrl
                .poll(&mut uart, &mut bank, &mut counter, |_, _, _| {})
                .is_err()
            {
                bank.zero_all();
            }
        }
    }

    #[exception]
    unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
        cortex_m::peripheral::SCB::sys_reset()
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        cortex_m::peripheral::SCB::sys_reset()
    }
}

#[cfg(all(target_os = "none", not(feature = "stm32f407")))]
mod app {
    use crate::bank::RecordingBank;
    use crate::counter::Counter;
    use crate::link::{SemiLink, Sink};
    use crate::{boot, model, semi, stack};
    use board::fixed::Fixed;
    use board::uart::{cmsdk, CmsdkUart, Mmio};
    use core::fmt::Write;
    use cortex_m_rt::{entry, exception, ExceptionFrame};
    use sapo_core::controller::{ActuatorBank, Clock, Controller, ControllerMemory, Link, Stats};
    use sapo_core::msg::{PlanReply, PlanRequest, Reply, Status, StopRule};
    use sapo_core::qnet::{kernel, QScratch};
    use sapo_core::real::Real;
    use sapo_core::N_MAX;

    /// The controller's working memory (about 70 KB): a zero-initialised static in `.bss`.
    static mut MEMORY: ControllerMemory = ControllerMemory::new();

    /// The console callback of the link loop, as one type for both modes (one copy of
    /// `Controller::poll` in flash).
    type OnReply<'a> = dyn FnMut(&Reply, Stats, &mut RecordingBank) + 'a;

    /// Instructions per SysTick tick, as calibrated at boot (the profile's unit).
    static PER_TICK: core::sync::atomic::AtomicU32 = core::sync::atomic::AtomicU32::new(1);

    /// With the `profile` feature: the request's per-phase account as one console line,
    /// `profile PHASE=INSTRUCTIONS/EVENTS/OPS ...` (phases with any count), then the counters
    /// cleared for the next request.
    fn write_profile(out: &mut semi::File) {
        if !cfg!(feature = "profile") {
            return;
        }
        let a = sapo_core::profile::snapshot();
        let per = PER_TICK.load(core::sync::atomic::Ordering::Relaxed) as u64;
        let _ = write!(out, "  profile");
        for p in sapo_core::profile::Phase::ALL {
            let i = p as usize;
            if a.ticks[i] != 0 || a.events[i] != 0 || a.ops[i] != 0 {
                let _ = write!(
                    out,
                    " {}={}/{}/{}",
                    p.name(),
                    a.ticks[i] as u64 * per,
                    a.events[i],
                    a.ops[i]
                );
            }
        }
        let _ = writeln!(out);
        sapo_core::profile::reset();
    }

    /// Nominal core clock of the target (STM32F407).
    const CORE_HZ: f64 = 168.0e6;

    /// Instructions as milliseconds at [`CORE_HZ`], for the console (one decimal).
    fn ms(instructions: u64) -> Fixed {
        Fixed::new(instructions as f64 / CORE_HZ * 1e3, 1)
    }

    fn fail(out: &mut semi::File, what: &str) -> ! {
        let _ = writeln!(out, "FAIL: {what}");
        semi::exit(false)
    }

    #[entry]
    fn main() -> ! {
        stack::paint();
        let Ok(mut out) = semi::File::stdout() else {
            semi::exit(false)
        };
        let Some(cp) = cortex_m::Peripherals::take() else {
            fail(&mut out, "core peripherals taken")
        };
        let mut counter = Counter::start(cp.SYST);
        let (ticks, per_tick) = counter.calibrate(1_000_000);
        let _ = writeln!(out, "counter: 2000000 loop instructions = {ticks} SysTick ticks -> {per_tick} instructions per tick");
        PER_TICK.store(per_tick as u32, core::sync::atomic::Ordering::Relaxed);

        // SAFETY: `main` runs once, so this is the only reference to the static ever made.
        let mem = unsafe { &mut *core::ptr::addr_of_mut!(MEMORY) };
        let mut line = [0u8; 512];
        let cmdline = semi::cmdline(&mut line).unwrap_or("");
        // The first word is the program (QEMU passes the kernel path when there are no args).
        let mut words = cmdline.split(' ').filter(|w| !w.is_empty()).skip(1);
        let mode = words.next();
        let mut ctrl = match boot::controller(mem) {
            Ok(c) => c,
            Err(e) => {
                // The safe state: every actuator at zero, and no plan is ever made.
                let mut bank = RecordingBank::new(sapo_core::M_MAX);
                bank.zero_all();
                let _ = writeln!(out, "{e}");
                let _ = writeln!(out, "refused: no controller, every actuator at zero force");
                if mode == Some("uart") {
                    let Ok(mut uart) = uart0() else {
                        fail(&mut out, "UART0")
                    };
                    boot::refuse_forever(&mut uart, &mut bank)
                }
                fail(&mut out, "model")
            }
        };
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
        let mut bank = RecordingBank::new(ctrl.plant().m());

        let ok = match mode {
            None => self_check(&mut ctrl, &mut bank, &mut counter, &mut out),
            Some("uart") => serve_uart(&mut ctrl, &mut bank, &mut counter, &mut out),
            Some(requests) => serve(
                &mut ctrl,
                &mut bank,
                &mut counter,
                &mut out,
                requests,
                words.next(),
            ),
        };
        let (used, avail) = stack::peak();
        let _ = writeln!(out, "stack: peak {used} of {avail} bytes");
        let _ = writeln!(out, "{}", if ok { "PASS" } else { "FAIL" });
        semi::exit(ok)
    }

    /// UART0 of the board (CMSDK APB UART, QEMU's first `-serial`) at [`board::uart::BAUD`].
    fn uart0() -> Result<CmsdkUart<Mmio>, board::uart::UartError> {
        // SAFETY: UART0's register block on mps2-an386; only this image drives it.
        let regs = unsafe { Mmio::new(cmsdk::UART0_BASE) };
        CmsdkUart::new(regs, cmsdk::CLOCK_HZ, board::uart::BAUD)
    }

    /// Serves request frames on UART0 until QEMU is stopped (the host ends the run).
    // Not inlined into `main`: its locals must not sit on the stack of every mode.
    #[inline(never)]
    fn serve_uart(
        ctrl: &mut Controller<'_>,
        bank: &mut RecordingBank,
        counter: &mut Counter,
        out: &mut semi::File,
    ) -> bool {
        let Ok(mut uart) = uart0() else {
            let _ = writeln!(out, "UART0: baud rate not reachable");
            return false;
        };
        let _ = writeln!(
            out,
            "link: UART0 (CMSDK APB UART at {:#010x}), {} baud, serving",
            cmsdk::UART0_BASE,
            board::uart::BAUD
        );
        let mut console = match semi::File::stdout() {
            Ok(f) => f,
            Err(_) => return false,
        };
        loop {
            // Through `dyn Link`: one copy of the link loop for both modes.
            let link: &mut dyn Link = &mut uart;
            let mut cb = |reply: &Reply, st: Stats, bank: &mut RecordingBank| {
                report_any(&mut console, reply, st, bank);
                let (used, avail) = stack::peak();
                let _ = writeln!(console, "  stack: peak {used} of {avail} bytes");
            };
            let r = ctrl.poll(link, bank, counter, &mut cb as &mut OnReply);
            if r.is_err() {
                let _ = writeln!(out, "link write failed");
                bank.zero_all();
            }
        }
    }

    fn report_any(out: &mut semi::File, reply: &Reply, st: Stats, bank: &mut RecordingBank) {
        match reply {
            Reply::Plan(p) => report(out, p, st, bank),
            Reply::Info(i) => {
                let _ = writeln!(
                    out,
                    "info id={} n={} m={} plant={:016x} weights={:016x}",
                    i.id, i.n, i.m, i.plant, i.weights
                );
            }
            Reply::Measure(r) => {
                let _ = write!(
                    out,
                    "measure id={} status={} detail={} sigma={} max_residual={} flagged=[",
                    r.id,
                    r.status,
                    r.detail,
                    Fixed::new(r.sigma, 6),
                    Fixed::new(r.max_residual, 6)
                );
                for (i, (j, f)) in r.flagged.iter().zip(&r.delivered).enumerate() {
                    let _ = write!(
                        out,
                        "{}{j}@{}",
                        if i > 0 { "," } else { "" },
                        Fixed::new(*f, 1)
                    );
                }
                let _ = writeln!(out, "]");
                if let Some(p) = &r.replan {
                    report(out, p, st, bank);
                }
            }
        }
    }

    fn report(out: &mut semi::File, reply: &PlanReply, st: Stats, bank: &mut RecordingBank) {
        let (commands, zeroed) = bank.take_commands();
        let _ = write!(
            out,
            "reply id={} status={} detail={} actuators=[",
            reply.id, reply.status, reply.detail
        );
        for (i, e) in reply.chosen.iter().enumerate() {
            let _ = write!(out, "{}{e}", if i > 0 { "," } else { "" });
        }
        let _ = write!(out, "] forces=[");
        write_forces(out, &reply.forces);
        let _ = writeln!(
            out,
            "] mg_before={} mg_after={} lp_solves={} commands={commands} zero_all={zeroed}",
            Fixed::new(reply.mg_before, 6),
            Fixed::new(reply.mg_after, 6),
            st.lp_solves
        );
        let _ = writeln!(
            out,
            "  episode {} instructions ({} ms at 168 MHz; policy {} ms, LP and state {} ms), request {} instructions ({} ms)",
            st.episode_ticks,
            ms(st.episode_ticks),
            ms(st.policy_ticks),
            ms(st.episode_ticks.saturating_sub(st.policy_ticks)),
            st.request_ticks,
            ms(st.request_ticks)
        );
        // The commanded state of every actuator, as the bank saw it.
        let _ = write!(out, "  bank=[");
        write_forces(out, &bank.forces[..bank.m]);
        let _ = writeln!(out, "]");
        write_profile(out);
    }

    /// Forces as a comma-separated list with two decimals (lbf), for the console.
    fn write_forces(out: &mut semi::File, forces: &[f32]) {
        for (i, f) in forces.iter().enumerate() {
            let _ = write!(out, "{}{}", if i > 0 { "," } else { "" }, Fixed::new(*f, 2));
        }
    }

    // Not inlined into `main`: its locals must not sit on the stack of every mode.
    #[inline(never)]
    fn serve(
        ctrl: &mut Controller<'_>,
        bank: &mut RecordingBank,
        counter: &mut Counter,
        out: &mut semi::File,
        requests: &str,
        replies: Option<&str>,
    ) -> bool {
        let Ok(input) = semi::File::open_read(requests) else {
            let _ = writeln!(out, "cannot open {requests}");
            return false;
        };
        let sink = match replies {
            Some(p) => match semi::File::create(p) {
                Ok(f) => Sink::File(f),
                Err(_) => {
                    let _ = writeln!(out, "cannot create {p}");
                    return false;
                }
            },
            None => match semi::File::stdout() {
                Ok(f) => Sink::Hex(f),
                Err(_) => return false,
            },
        };
        let mut link = SemiLink::new(input, sink);
        sapo_core::profile::reset();
        let mut console = match semi::File::stdout() {
            Ok(f) => f,
            Err(_) => return false,
        };
        let mut cb = |reply: &Reply, st: Stats, bank: &mut RecordingBank| {
            report_any(&mut console, reply, st, bank)
        };
        let r = ctrl.poll(
            &mut link as &mut dyn Link,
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

    /// The DSP kernel (SMLAD) against the portable one on pseudo-random vectors of every tail
    /// length: int8 weights, int16 activations over their whole range (the second input `y`
    /// of the two-candidate kernel as well); returns the number of cases and of mismatches.
    /// The LP's f32 kernels ([`Real::mul_add1`], [`Real::mul_add4`]; assembly on this
    /// target) against the scalar loop `o = o + s x` one column after another, bit for bit,
    /// over lengths around the 4-element blocks and values spanning many binades.
    // Not inlined into `main`: its locals must not sit on the stack of every mode.
    #[inline(never)]
    fn fpu_kernel_check() -> (u32, u32) {
        let mut bits = xorshift(0x9E37_79B9);
        let mut next = || {
            let seed = bits();
            let mant = (seed >> 9) as f32 / (1u32 << 23) as f32 - 0.5;
            mant * libm::exp2f(((seed & 0x1f) as f32) - 16.0)
        };
        let mut cols = [[0f32; 64]; 4];
        let (mut a, mut b) = ([0f32; 64], [0f32; 64]);
        let (mut cases, mut bad) = (0, 0);
        for len in (0..=21).chain([63, 64]) {
            for v in cols.iter_mut().flat_map(|c| c[..len].iter_mut()) {
                *v = next();
            }
            for (x, y) in a[..len].iter_mut().zip(b[..len].iter_mut()) {
                *x = next();
                *y = *x;
            }
            let s = [next(), next(), next(), next()];
            let c = [
                &cols[0][..len],
                &cols[1][..len],
                &cols[2][..len],
                &cols[3][..len],
            ];
            f32::mul_add4(&mut a[..len], c, s);
            f32::mul_add1(&mut a[..len], c[0], s[1]);
            for (k, col) in c.iter().enumerate() {
                for (y, &x) in b[..len].iter_mut().zip(col.iter()) {
                    *y = core::hint::black_box(*y + s[k] * x);
                }
            }
            for (y, &x) in b[..len].iter_mut().zip(c[0].iter()) {
                *y = core::hint::black_box(*y + s[1] * x);
            }
            cases += 1;
            if a[..len]
                .iter()
                .zip(&b[..len])
                .any(|(x, y)| x.to_bits() != y.to_bits())
            {
                bad += 1;
            }
            // The four-lane dot product.
            let mut lanes = [0f32; 4];
            for (i, (&x, &y)) in a[..len].iter().zip(&b[..len]).enumerate() {
                let l = if i < 4 * (len / 4) { i % 4 } else { 0 };
                lanes[l] = core::hint::black_box(lanes[l] + x * y);
            }
            let want = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
            cases += 1;
            if f32::dot(&a[..len], &b[..len]).to_bits() != want.to_bits() {
                bad += 1;
            }
            // The ratio test's scan: the first `|r + t w| >= dd` (a NaN stops it too), with
            // thresholds that stop it at various places and never.
            for (q, dd) in [0.25f32, 1.0, 4.0, f32::INFINITY].into_iter().enumerate() {
                if q == 1 && len > 2 {
                    a[len / 2] = f32::NAN;
                }
                let t = libm::fabsf(s[0]);
                let want = (0..len)
                    .position(|i| {
                        let v = libm::fabsf(core::hint::black_box(a[i] + t * b[i]));
                        v.partial_cmp(&dd) != Some(core::cmp::Ordering::Less)
                    })
                    .unwrap_or(len);
                cases += 1;
                if f32::count_below(&a[..len], &b[..len], t, dd) != want {
                    bad += 1;
                }
            }
        }
        (cases, bad)
    }

    /// Marsaglia's xorshift32 stream from `seed` (test data for the kernel checks).
    fn xorshift(mut seed: u32) -> impl FnMut() -> u32 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        }
    }

    // Not inlined into `main`: its locals must not sit on the stack of every mode.
    #[inline(never)]
    fn kernel_check() -> (u32, u32) {
        let mut next = xorshift(0x2545_F491);
        let mut x = [0i16; 360];
        let mut y = [0i16; 360];
        let mut wa = [0i8; 360];
        let mut wb = [0i8; 360];
        let mut packed = [0u32; kernel::packed_words(360)];
        let (mut cases, mut bad) = (0, 0);
        for len in (0..=40).chain([354, 355, 357, 360]) {
            for v in x[..len].iter_mut().chain(y[..len].iter_mut()) {
                *v = (next() >> 16) as u16 as i16;
            }
            for v in wa[..len].iter_mut().chain(wb[..len].iter_mut()) {
                *v = (next() >> 24) as u8 as i8;
            }
            let words = kernel::pack(&x[..len], &mut packed);
            let tail = &x[4 * (len / 4)..len];
            let (a, b) = kernel::dot2_packed(&wa[..len], &wb[..len], &packed[..words], tail);
            let c = kernel::dot1_packed(&wa[..len], &packed[..words], tail);
            // The two-candidate kernel (assembly group loop) on (x, y) as inputs.
            let mut packed2 = [0u32; 2 * kernel::packed_words(360)];
            let w2 = kernel::pack_pair(&x[..len], &y[..len], &mut packed2);
            let (p, q) =
                kernel::dot_pair_packed(&wa[..len], &packed2[..w2], tail, &y[4 * (len / 4)..len]);
            let pair_ok = p == kernel::dot_ref(&wa[..len], &x[..len])
                && q == kernel::dot_ref(&wa[..len], &y[..len]);
            cases += 1;
            if !pair_ok
                || a != kernel::dot_ref(&wa[..len], &x[..len])
                || b != kernel::dot_ref(&wb[..len], &x[..len])
                || c != a
            {
                bad += 1;
            }
        }
        (cases, bad)
    }

    // Not inlined into `main`: its locals must not sit on the stack of every mode.
    #[inline(never)]
    fn self_check(
        ctrl: &mut Controller<'_>,
        bank: &mut RecordingBank,
        counter: &mut Counter,
        out: &mut semi::File,
    ) -> bool {
        let (cases, bad) = kernel_check();
        let _ =
            writeln!(
            out,
            "kernel: {} SMLAD/SXTB16 ({}) vs portable dot product: {cases} cases, {bad} mismatches",
            if kernel::NATIVE_DSP { "native" } else { "emulated" },
            if kernel::NATIVE_DSP { "inline asm" } else { "software" }
        );
        let mut ok = bad == 0;
        let (fcases, fbad) = fpu_kernel_check();
        let _ = writeln!(
            out,
            "kernel: VLDM/VMLA mul_add1/mul_add4/dot/count_below vs the scalar f32 loop: {fcases} cases, {fbad} mismatches"
        );
        ok &= fbad == 0;
        if let Some(q) = ctrl.qnet() {
            // The quantised pass alone: one step's shared blocks and one candidate row.
            let mut scratch = QScratch::new();
            let n = q.n();
            let mut x = [0f32; 2 * N_MAX];
            for (i, v) in x[..(q.features().blocks() - 1) * n].iter_mut().enumerate() {
                *v = 0.05 * libm::sinf(0.1 * i as f32);
            }
            let t0 = counter.now();
            let r0 = q.begin_step(&x[..(q.features().blocks() - 1) * n], &mut scratch);
            let t1 = counter.now();
            let r1 = q.row_advantage(&x[..n], &mut scratch);
            let t2 = counter.now();
            let r2 = q.row_advantage_pair(&x[..n], &x[n..2 * n], &mut scratch);
            let t3 = counter.now();
            // The controller's path: layer 1's u block folded through U (accumulators given).
            let acc = [1000i32; sapo_core::qnet::H_MAX];
            let h1 = q.hidden().0;
            let t4 = counter.now();
            let r3 = q.advantage_pair_from_u_acc(&acc[..h1], &acc[..h1], &mut scratch);
            let t5 = counter.now();
            ok &= r0.is_ok() && r1.is_ok() && r2.is_ok() && r3.is_ok();
            let _ = writeln!(
                out,
                "quantised pass: begin_step {} instructions, one candidate row {}, a pair of rows {}, a pair from folded layer-1 accumulators {}",
                t1 - t0,
                t2 - t1,
                t3 - t2,
                t5 - t4
            );
        }
        // A gap the actuators can mostly remove: psi = -U F* plus a ripple they cannot.
        let (n, m) = (ctrl.plant().n(), ctrl.plant().m());
        let mut psi = [0f32; N_MAX];
        for j in 0..m {
            let f = 400.0 * libm::sinf(1.7 * j as f32 + 0.3);
            for (p, &u) in psi[..n].iter_mut().zip(ctrl.plant().column(j)) {
                *p -= u * f;
            }
        }
        for (i, p) in psi[..n].iter_mut().enumerate() {
            *p += 0.002 * libm::sinf(0.37 * i as f32);
        }
        let mut mg10 = 0.0;
        for (id, stop, top) in [
            (1u32, StopRule::Count(10), 1u8),
            (2, StopRule::Count(10), 3),
            (3, StopRule::Count(3), 1),
            (4, StopRule::Spec { mg: 0.0, max: 10 }, 1),
        ] {
            let stop = match stop {
                StopRule::Spec { max, .. } => StopRule::Spec {
                    mg: 1.5 * mg10,
                    max,
                },
                s => s,
            };
            let Some(req) = PlanRequest::new(id, stop, top, &psi[..n]) else {
                return false;
            };
            let reply = ctrl.handle_request(&req, bank, counter);
            let _ = match stop {
                StopRule::Count(k) => {
                    writeln!(
                        out,
                        "self-check episode {id}: {k} actuators, check_top {top}"
                    )
                }
                StopRule::Spec { mg, max } => writeln!(
                    out,
                    "self-check episode {id}: spec mg <= {} with at most {max}, check_top {top}",
                    Fixed::new(mg, 6)
                ),
            };
            report(out, &reply, ctrl.stats(), bank);
            if id == 1 {
                mg10 = reply.mg_after;
            }
            ok &= reply.status == Status::Ok && reply.mg_after < reply.mg_before;
        }
        // A bad measurement is refused and zeroes every actuator.
        psi[7] = f32::NAN;
        if let Some(req) = PlanRequest::new(9, StopRule::Count(10), 1, &psi[..n]) {
            let reply = ctrl.handle_request(&req, bank, counter);
            let (_, zeroed) = bank.take_commands();
            let _ = writeln!(
                out,
                "self-check NaN measurement: status={} detail={} zero_all={zeroed}",
                reply.status, reply.detail
            );
            ok &= reply.status == Status::BadMeasurement && reply.detail == 7 && zeroed == 1;
            ok &= bank.forces.iter().all(|&f| f == 0.0);
        }
        let _ = writeln!(
            out,
            "clock: {} ticks per us nominal",
            counter.ticks_per_us()
        );
        ok
    }

    #[exception]
    unsafe fn HardFault(_ef: &ExceptionFrame) -> ! {
        semi::exit(false)
    }

    #[panic_handler]
    fn panic(_: &core::panic::PanicInfo) -> ! {
        // No Debug formatting here: it would pull the formatting machinery into every panic
        // path. The exit status tells the host that the image failed.
        semi::exit(false)
    }
}

#[cfg(not(target_os = "none"))]
fn main() {}
