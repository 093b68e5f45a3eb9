//! The image's self-check (`cargo run -p firmware --profile firmware --target
//! thumbv7em-none-eabihf` with no arguments): the DSP and FPU kernels against the portable
//! code, the quantised pass timed alone, four episodes on a built-in gap (M = 10, the top-3
//! LP check, M = 3, a spec) that must each improve the gap, and a NaN measurement that must
//! be refused and zero every actuator. [`run`] returns whether everything passed; the image
//! prints the stack's peak after it and exits with the result.
//!
//! Each part is its own never-inlined function, so that its buffers (the kernel checks'
//! vectors, the quantised pass's 10 KB scratch) live on the stack only while it runs and never
//! under an episode, whose own depth (the controller, the planner, the LP) is the image's
//! deepest. The episodes share one request (2 KB of gap) that is edited between them.
//!
//! Written against the core's [`Clock`] and [`core::fmt::Write`], so it also runs on the host
//! (`cargo test -p firmware`), with the same episodes and verdict.

use crate::bank::RecordingBank;
use crate::console::report;
use crate::fixed::Fixed;
use core::fmt::Write;
use sapo_core::clock::Clock;
use sapo_core::controller::Controller;
use sapo_core::net::qnet::{kernel, QNet, QScratch};
use sapo_core::real::Real;
use sapo_core::wire::msg::{PlanRequest, Status, StopRule};
use sapo_core::N_MAX;

/// Runs every check, printing one line (or a reply's lines) each; whether all passed.
pub fn run<C: Clock>(
    ctrl: &mut Controller<'_>,
    bank: &mut RecordingBank,
    clock: &mut C,
    out: &mut impl Write,
) -> bool {
    let (cases, bad) = kernel_check();
    let _ = writeln!(
        out,
        "kernel: {} SMLAD/SXTB16 ({}) vs portable dot product: {cases} cases, {bad} mismatches",
        if kernel::NATIVE_DSP {
            "native"
        } else {
            "emulated"
        },
        if kernel::NATIVE_DSP {
            "inline asm"
        } else {
            "software"
        }
    );
    let mut ok = bad == 0;
    let (fcases, fbad) = fpu_kernel_check();
    let _ = writeln!(
        out,
        "kernel: VLDM/VMLA mul_add1/mul_add4/dot/count_below vs the scalar f32 loops: {fcases} cases, {fbad} bit mismatches"
    );
    ok &= fbad == 0;
    if let Some(q) = ctrl.qnet() {
        ok &= quantised_pass(q, clock, out);
    }
    ok &= episodes(ctrl, bank, clock, out);
    let _ = writeln!(out, "clock: {} ticks per us nominal", clock.ticks_per_us());
    ok
}

/// The quantised pass alone: one step's shared blocks, one candidate row, a pair of rows,
/// and a pair from folded layer-1 accumulators; whether every part ran.
#[inline(never)]
fn quantised_pass<C: Clock>(q: &QNet<'_>, clock: &mut C, out: &mut impl Write) -> bool {
    let mut scratch = QScratch::new();
    let n = q.n();
    let mut x = [0f32; 2 * N_MAX];
    let shared = (q.features().blocks() - 1) * n;
    for (i, v) in x[..shared].iter_mut().enumerate() {
        *v = 0.05 * libm::sinf(0.1 * i as f32);
    }
    let t0 = clock.now();
    let r0 = q.begin_step(&x[..shared], &mut scratch);
    let t1 = clock.now();
    let r1 = q.row_advantage(&x[..n], &mut scratch);
    let t2 = clock.now();
    let r2 = q.row_advantage_pair(&x[..n], &x[n..2 * n], &mut scratch);
    let t3 = clock.now();
    // The controller's path: layer 1's u block folded through U (accumulators given).
    let acc = [1000i32; sapo_core::net::qnet::H_MAX];
    let h1 = q.hidden().0;
    let t4 = clock.now();
    let r3 = q.advantage_pair_from_u_acc(&acc[..h1], &acc[..h1], &mut scratch);
    let t5 = clock.now();
    let _ = writeln!(
        out,
        "quantised pass: begin_step {} instructions, one candidate row {}, a pair of rows {}, a pair from folded layer-1 accumulators {}",
        t1 - t0,
        t2 - t1,
        t3 - t2,
        t5 - t4
    );
    r0.is_ok() && r1.is_ok() && r2.is_ok() && r3.is_ok()
}

/// The four episodes and the NaN measurement, through the controller's request path.
#[inline(never)]
fn episodes<C: Clock>(
    ctrl: &mut Controller<'_>,
    bank: &mut RecordingBank,
    clock: &mut C,
    out: &mut impl Write,
) -> bool {
    // A gap the actuators can mostly remove: psi = -U F* plus a ripple they cannot.
    let (n, m) = (ctrl.plant().n(), ctrl.plant().m());
    let Some(mut req) = PlanRequest::new(0, StopRule::Count(1), 1, &[]) else {
        return false;
    };
    if req.psi.resize(n, 0.0).is_err() {
        return false;
    }
    for j in 0..m {
        let f = 400.0 * libm::sinf(1.7 * j as f32 + 0.3);
        for (p, &u) in req.psi.iter_mut().zip(ctrl.plant().column(j)) {
            *p -= u * f;
        }
    }
    for (i, p) in req.psi.iter_mut().enumerate() {
        *p += 0.002 * libm::sinf(0.37 * i as f32);
    }
    let mut ok = true;
    let mut mg10 = 0.0;
    for (id, stop, top) in [
        (1u32, StopRule::Count(10), 1u8),
        (2, StopRule::Count(10), 3),
        (3, StopRule::Count(3), 1),
        (4, StopRule::Spec { mg: 0.0, max: 10 }, 1),
    ] {
        req.id = id;
        req.search.check_top = top;
        req.stop = match stop {
            StopRule::Spec { max, .. } => StopRule::Spec {
                mg: 1.5 * mg10,
                max,
            },
            s => s,
        };
        let reply = ctrl.handle_request(&req, bank, clock);
        let _ = match req.stop {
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
    req.id = 9;
    req.stop = StopRule::Count(10);
    req.search.check_top = 1;
    req.psi[7] = f32::NAN;
    let reply = ctrl.handle_request(&req, bank, clock);
    let (_, zeroed) = bank.take_commands();
    let _ = writeln!(
        out,
        "self-check NaN measurement: status={} detail={} zero_all={zeroed}",
        reply.status, reply.detail
    );
    ok &= reply.status == Status::BadMeasurement && reply.detail == 7 && zeroed == 1;
    ok & bank.forces.iter().all(|&f| f == 0.0)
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

/// The DSP kernel (SMLAD) against the portable one on pseudo-random vectors of every tail
/// length: int8 weights, int16 activations over their whole range (the second input `y` of
/// the two-candidate kernel as well); returns the number of cases and of mismatches.
#[inline(never)]
fn kernel_check() -> (u32, u32) {
    let mut next = xorshift(0x2545_F491);
    let mut x = [0i16; 360];
    let mut y = [0i16; 360];
    let mut wa = [0i8; 360];
    let mut wb = [0i8; 360];
    let mut packed = [0u32; kernel::packed_words(360)];
    let mut packed2 = [0u32; 2 * kernel::packed_words(360)];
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

/// The LP's f32 kernels ([`Real::mul_add1`], [`Real::mul_add4`], [`Real::dot`],
/// [`Real::count_below`]; assembly on the target) against their scalar loops (`o = o + s x`
/// one column after another, the four-lane dot product, the scan), bit for bit, over lengths
/// around the 4-element blocks and values spanning many binades; `(cases, mismatches)`.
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
        // The four-lane dot product ([`Real::dot`]).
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
        // The ratio test's scan ([`Real::count_below`]): the first `|r + t w| >= dd` (a NaN
        // stops it too), with thresholds that stop it at various places and never.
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use sapo_core::clock::NoClock;
    use sapo_core::controller::ControllerMemory;
    use std::boxed::Box;
    use std::string::String;

    #[test]
    fn the_self_check_passes_on_the_host_with_the_committed_model() {
        // The image's boot path, on the host, in a leaked (static) working memory.
        let mem: &'static mut ControllerMemory = Box::leak(Box::new(ControllerMemory::new()));
        let mut ctrl = crate::boot::controller(mem).unwrap();
        let mut bank = RecordingBank::new(ctrl.plant().m());
        let mut out = String::new();
        let ok = run(&mut ctrl, &mut bank, &mut NoClock, &mut out);
        assert!(ok, "{out}");
        assert_eq!(out.matches("status=ok").count(), 4, "{out}");
        assert!(
            out.contains("self-check NaN measurement: status=bad measurement detail=7 zero_all=1"),
            "{out}"
        );
        assert!(
            out.contains("0 mismatches") && out.contains("0 bit mismatches"),
            "{out}"
        );
    }
}
