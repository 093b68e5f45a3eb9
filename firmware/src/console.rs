//! The console lines of the QEMU image (semihosting), one or two per reply: what was
//! planned, the forces the bank saw, and the instructions it took. Written against
//! [`core::fmt::Write`], so they are the same for every mode and testable on the host; the
//! QEMU tests parse them (`episode N instructions`, `stack: peak`).

use crate::bank::RecordingBank;
use crate::fixed::Fixed;
use core::fmt::Write;
use sapo_core::controller::Stats;
use sapo_core::wire::msg::{PlanReply, Reply};

/// Nominal core clock of the target (STM32F407).
pub const CORE_HZ: f64 = 168.0e6;

/// Instructions as milliseconds at [`CORE_HZ`], for the console (one decimal).
pub fn ms(instructions: u64) -> Fixed {
    Fixed::new(instructions as f64 / CORE_HZ * 1e3, 1)
}

/// The lines of any reply.
pub fn report_any(out: &mut impl Write, reply: &Reply, st: Stats, bank: &mut RecordingBank) {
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

/// The lines of a plan reply: the plan, its timing, and the bank's commanded forces.
pub fn report(out: &mut impl Write, reply: &PlanReply, st: Stats, bank: &mut RecordingBank) {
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
    profile_line(out);
}

/// With the `profile` feature, the request's per-phase account (`sapo_core::profile`) as one
/// line, `  profile PHASE=INSTRUCTIONS/ENTRIES/OPERATIONS ...` for every phase with a count
/// (the QEMU tests sum them over requests), then the counters cleared for the next request;
/// without it, nothing.
pub fn profile_line(out: &mut impl Write) {
    if !cfg!(feature = "profile") {
        return;
    }
    let a = sapo_core::profile::snapshot();
    #[cfg(target_os = "none")]
    let per = crate::counter::per_tick();
    #[cfg(not(target_os = "none"))]
    let per = 1u64;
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

/// Forces as a comma-separated list with two decimals (lbf), for the console.
pub fn write_forces(out: &mut impl Write, forces: &[f32]) {
    for (i, f) in forces.iter().enumerate() {
        let _ = write!(out, "{}{}", if i > 0 { "," } else { "" }, Fixed::new(*f, 2));
    }
}

/// The stack line (`stack: peak USED of SIZE bytes, headroom H %`).
pub fn stack_line(out: &mut impl Write, used: usize, size: usize) {
    let headroom = if size == 0 {
        0.0
    } else {
        100.0 * (size as f64 - used as f64) / size as f64
    };
    let _ = writeln!(
        out,
        "stack: peak {used} of {size} bytes, headroom {} %",
        Fixed::new(headroom, 1)
    );
}
