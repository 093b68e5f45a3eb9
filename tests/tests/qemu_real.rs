//! Real test pairs through the real controller image in QEMU, checked against the same
//! controller on the desktop: the plain policy and its top-3 check, and the planner's default
//! search (`PlannerConfig::SEARCH`: beam 4, top 3, best-improvement swaps) with the M = 10 and
//! the M = 5 agent, plus a deadline far too short for the search.
//!
//! The image is built with the surrogate fitted from the real data set and the trained M = 10
//! SAPO-RL agent committed in `models/` (delta features), quantised by the exporter
//! (`SAPO_AGENT=FILE.safetensors` picks another checkpoint), through
//! `SAPO_FIRMWARE_MODEL`, into its own target directory. All 30 real test pairs at M = 10 (the
//! plain policy) and three with the top-3 LP check go through `firmware/qemu-run.sh`; each
//! reply must equal the desktop controller's actuators, MG to 1e-4 relative and forces to 1e-3
//! lbf, and every episode must fit the budget by the image's instruction count (100 ms
//! at 168 MHz plain, 250 ms with the top-3 check).
//!
//! Every run also reports the stack's painted peak, which must leave at least a quarter of the
//! stack untouched: in file mode with both agents, and over UART0 with the M = 5 agent for
//! the deepest requests (the default search, then a measurement with a dead actuator, which
//! the controller flags and re-plans with the same search).
//!
//! Needs the data set (`SAPO_DATA`, default `../shared/data/lutz2024`), `qemu-system-arm`, the
//! thumb target and flip-link: without them the test prints a notice and passes, unless `CI`
//! is set.
#![allow(clippy::unwrap_used)]

use sapo::agent::{export_blob, surrogate_blob, FloatNet, Rounding, CALIBRATION_STATES};
use sapo::link::Transport;
use sapo_core::clock::NoClock;
use sapo_core::controller::{Controller, ControllerMemory};
use sapo_core::model::blob::{parse_qnet, parse_surrogate, AlignedBlob};
use sapo_core::plan::planner::PlannerConfig;
use sapo_core::wire::msg::{
    MeasureRequest, PlanReply, PlanRequest, Reply, Request, Search, SearchCut, Status, StopRule,
};
use sapo_tests::{
    build_firmware, episode_instructions, episode_ms, fits_the_part, frames, missing, ms_at_168mhz,
    replies, root, stack_headroom, NullBank, FIRMWARE_TOOLS,
};

/// Least headroom of the stack at its painted peak.
const MIN_HEADROOM: f64 = 0.25;
use std::path::PathBuf;
use std::process::Command;

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/data/lutz2024"));
    if dir.join("pairs.csv").is_file() {
        Some(dir)
    } else {
        missing(&format!("the real data set at {}", dir.display()));
        None
    }
}

/// A firmware image built with the real surrogate and a trained agent, and the blobs in it.
struct Image {
    dir: PathBuf,
    elf: PathBuf,
    wb: Vec<u8>,
    sb: Vec<u8>,
}

impl Image {
    /// Exports `agent` for the real surrogate and builds an image with it (into its own target
    /// directory `target/thumbv7em-<tag>`); checks the image's flash and static RAM budgets.
    fn build(inst: &sapo::Instance, agent: &std::path::Path, tag: &str) -> Option<Image> {
        let s = &inst.surrogate;
        let net = FloatNet::load(agent).unwrap();
        let wb = export_blob(
            &net,
            s,
            &inst.training_pairings(),
            CALIBRATION_STATES,
            Rounding::default(),
        )
        .unwrap()
        .blob;
        let sb = surrogate_blob(s).unwrap();
        let dir = std::env::temp_dir().join(format!("sapo-{tag}-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("weights.bin"), &wb).unwrap();
        std::fs::write(dir.join("surrogate.bin"), &sb).unwrap();
        let Some(elf) = build_firmware(Some(&dir), &root().join(format!("target/thumbv7em-{tag}")))
        else {
            missing(FIRMWARE_TOOLS);
            return None;
        };
        // The trained agent's image fits the part too (its weights are the largest model's).
        fits_the_part(
            &elf,
            &format!("image with {} ({} B weights)", agent.display(), wb.len()),
        );
        Some(Image { dir, elf, wb, sb })
    }

    /// Sends `reqs` through the image in QEMU; the replies and the console.
    fn run(&self, reqs: &[PlanRequest]) -> (Vec<PlanReply>, String) {
        let (req, rep) = (self.dir.join("requests.bin"), self.dir.join("replies.bin"));
        std::fs::write(&req, frames(reqs, None)).unwrap();
        let out = Command::new(root().join("firmware/qemu-run.sh"))
            .current_dir(root())
            .arg(&self.elf)
            .arg(&req)
            .arg(&rep)
            .output()
            .unwrap();
        let console = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            out.status.success(),
            "QEMU run failed: {console}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let got = replies(&std::fs::read(&rep).unwrap());
        assert_eq!(got.len(), reqs.len());
        self.check_stack(&console, "file mode");
        (got, console)
    }

    /// Asserts the console's stack peak leaves at least [`MIN_HEADROOM`] of the stack.
    fn check_stack(&self, console: &str, mode: &str) {
        let (used, size, headroom) = stack_headroom(console);
        eprintln!(
            "{mode}, {}: stack peak {used} of {size} B, headroom {:.1} %",
            self.elf.display(),
            100.0 * headroom
        );
        assert!(
            headroom >= MIN_HEADROOM,
            "{mode}: stack peak {used} of {size} B"
        );
    }

    /// Boots the image on UART0 (`sapo::link::Client::qemu`) and sends, for each pair, the
    /// default search plan and then the measurement of that plan with its first actuator
    /// dead (the controller flags it and re-plans with the same search: the deepest
    /// requests); checks the flags and the stack's peak over the whole session.
    fn uart_closed_loop(
        &self,
        inst: &sapo::Instance,
        stop: StopRule,
        pairs: &[&sapo::problem::Pair],
    ) {
        let s = &inst.surrogate;
        let log = self.dir.join("uart.log");
        let mut client =
            sapo::link::Client::qemu(&self.elf, Some(&log), std::time::Duration::from_secs(120))
                .unwrap();
        for (k, p) in pairs.iter().enumerate() {
            let id = 2 * k as u32 + 1;
            let plan = match client
                .call(&Request::Plan(search_request(id, stop, &f32_psi(p), 0)))
                .unwrap()
            {
                Reply::Plan(r) => r,
                r => panic!("{r:?}"),
            };
            assert_eq!(plan.status, Status::Ok, "{}", p.name);
            let dead = plan.chosen[0] as usize;
            let mut f = vec![0.0; s.m];
            for (&e, &v) in plan.chosen.iter().zip(&plan.forces) {
                if e as usize != dead {
                    f[e as usize] = v as f64;
                }
            }
            let measured: Vec<f32> = s.apply(&p.psi, &f).iter().map(|&v| v as f32).collect();
            let meas = MeasureRequest {
                id: id + 1,
                plan: id,
                psi: heapless::Vec::from_slice(&measured).unwrap(),
            };
            match client.call(&Request::Measure(meas)).unwrap() {
                Reply::Measure(r) => {
                    assert_eq!(r.status, Status::Ok, "{}", p.name);
                    assert!(
                        r.flagged.contains(&(dead as u8)),
                        "{}: {:?}",
                        p.name,
                        r.flagged
                    );
                    assert!(r.replan.is_some(), "{}", p.name);
                }
                r => panic!("{r:?}"),
            }
        }
        drop(client);
        let console = std::fs::read_to_string(&log).unwrap();
        self.check_stack(
            &console,
            &format!(
                "UART mode ({} search plans, measures with a dead actuator, search re-plans)",
                pairs.len()
            ),
        );
    }

    /// Checks QEMU's replies against the same controller on the desktop (no clock there, so
    /// the requests must carry no deadline): same status and actuators, MG to 1e-4 relative,
    /// forces to 1e-3 lbf, the same LP solve count.
    fn check_against_desktop(&self, reqs: &[PlanRequest], got: &[PlanReply]) {
        let sv_store = AlignedBlob::from_bytes(&self.sb);
        let sv = parse_surrogate(sv_store.as_bytes()).unwrap();
        let plant = sv.plant().unwrap();
        let q = parse_qnet(&self.wb).unwrap();
        let mut mem = Box::new(ControllerMemory::new());
        let mut ctrl = Controller::new(plant, Some(q), &mut mem).unwrap();
        for (g, r) in got.iter().zip(reqs) {
            assert_eq!(
                r.search.deadline_us, None,
                "desktop comparison needs requests without deadline"
            );
            let w = ctrl.handle_request(r, &mut NullBank, &mut NoClock);
            assert_eq!(g.status, Status::Ok, "request {}", g.id);
            assert_eq!((g.id, g.status), (w.id, w.status));
            assert_eq!(g.chosen, w.chosen, "request {}: actuators differ", g.id);
            assert_eq!(
                g.lp_solves, w.lp_solves,
                "request {}: LP solves differ",
                g.id
            );
            let rel = (g.mg_after - w.mg_after).abs() / w.mg_after.max(1e-12);
            assert!(
                rel <= 1e-4,
                "request {}: MG {} (QEMU) vs {} (desktop)",
                g.id,
                g.mg_after,
                w.mg_after
            );
            for (a, b) in g.forces.iter().zip(&w.forces) {
                assert!((a - b).abs() <= 1e-3, "request {}: force {a} vs {b}", g.id);
            }
        }
    }
}

impl Drop for Image {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The real data set, if it and `qemu-system-arm` are there (else a notice, or a failure
/// under CI).
fn real_instance_with_qemu() -> Option<sapo::Instance> {
    let data = data_dir()?;
    if Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_err()
    {
        missing("qemu-system-arm");
        return None;
    }
    Some(sapo::data::load_dataset(&data, None).unwrap())
}

/// `(min, median, max)`.
fn stats(v: &[f64]) -> (f64, f64, f64) {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    (s[0], s[s.len() / 2], s[s.len() - 1])
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    v.iter().sum::<f64>() / v.len() as f64
}

/// The default search request for one pair (under a deadline if `deadline_ms > 0`).
fn search_request(id: u32, stop: StopRule, psi: &[f32], deadline_ms: u32) -> PlanRequest {
    let c = PlannerConfig {
        deadline_us: (deadline_ms > 0).then_some(deadline_ms as u64 * 1000),
        ..PlannerConfig::SEARCH
    };
    PlanRequest::new(id, stop, 0, psi)
        .unwrap()
        .with_search(Search::try_from(c).unwrap())
}

fn f32_psi(p: &sapo::problem::Pair) -> Vec<f32> {
    p.psi.iter().map(|&v| v as f32).collect()
}

#[test]
fn real_test_pairs_through_the_qemu_image_match_the_desktop_controller() {
    let Some(inst) = real_instance_with_qemu() else {
        return;
    };
    let agent = std::env::var_os("SAPO_AGENT")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("models/sapo-rl-m10.safetensors"));
    let Some(image) = Image::build(&inst, &agent, "real") else {
        return;
    };
    // Every test pair with the plain policy, three of them with the top-3 LP check, every pair
    // with the default search, and three with the search under a deadline far too short for it.
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    assert_eq!(pairs.len(), 30, "the data set's 30 test pairs");
    let np = pairs.len();
    let mut reqs = Vec::new();
    for (i, p) in pairs.iter().chain(pairs.iter().take(3)).enumerate() {
        let top = if i >= np { 3 } else { 1 };
        reqs.push(PlanRequest::new(300 + i as u32, StopRule::Count(10), top, &f32_psi(p)).unwrap());
    }
    for (i, p) in pairs.iter().enumerate() {
        reqs.push(search_request(
            400 + i as u32,
            StopRule::Count(10),
            &f32_psi(p),
            0,
        ));
    }
    const DEADLINE_MS: u32 = 150;
    let late: Vec<PlanRequest> = pairs
        .iter()
        .take(3)
        .enumerate()
        .map(|(i, p)| {
            search_request(
                500 + i as u32,
                StopRule::Count(10),
                &f32_psi(p),
                DEADLINE_MS,
            )
        })
        .collect();
    let all: Vec<PlanRequest> = reqs.iter().cloned().chain(late.iter().cloned()).collect();
    let (got_all, console) = image.run(&all);
    let (got, got_late) = got_all.split_at(reqs.len());
    image.check_against_desktop(&reqs, got);
    // The instruction-count estimate per episode (168 MHz at one instruction per cycle),
    // in request order: the budgets are 100 ms plain and 250 ms with the top-3 check.
    let ms: Vec<f64> = episode_instructions(&console)
        .into_iter()
        .map(ms_at_168mhz)
        .collect();
    assert_eq!(
        ms.len(),
        all.len(),
        "one episode line per request:\n{console}"
    );
    let (plain, rest) = ms.split_at(np);
    let (top3, rest) = rest.split_at(3);
    let (search, late_ms) = rest.split_at(np);
    let (lo, med, hi) = stats(plain);
    eprintln!("episode at M = 10, {} pairs: min {lo:.1} ms, median {med:.1} ms, max {hi:.1} ms at 168 MHz", plain.len());
    // The firmware's split of each plain episode: "policy P ms, LP and state L ms".
    let split = |key| -> Vec<f64> { episode_ms(&console, key).into_iter().take(np).collect() };
    let (pol, lp) = (split("policy "), split("LP and state "));
    if pol.len() == plain.len() && lp.len() == plain.len() {
        let (p0, _, p1) = stats(&pol);
        let (l0, _, l1) = stats(&lp);
        eprintln!("  of which policy {p0:.1}-{p1:.1} ms, LP and state {l0:.1}-{l1:.1} ms");
    }
    let (lo3, med3, hi3) = stats(top3);
    eprintln!(
        "with the top-3 check, {} pairs: min {lo3:.1} ms, median {med3:.1} ms, max {hi3:.1} ms",
        top3.len()
    );
    assert!(
        hi <= 100.0,
        "an M = 10 episode took {hi:.1} ms at 168 MHz (budget 100)"
    );
    assert!(
        hi3 <= 250.0,
        "a top-3 episode took {hi3:.1} ms at 168 MHz (budget 250)"
    );

    // The default search: quality, cost, time.
    let got_search = &got[np + 3..];
    let mg_search = mean(got_search.iter().map(|r| r.mg_after as f64));
    let mg_plain = mean(got[..np].iter().map(|r| r.mg_after as f64));
    let lps = mean(got_search.iter().map(|r| r.lp_solves as f64));
    let (s0, smed, s1) = stats(search);
    eprintln!(
        "default search ({:?}) at M = 10, {np} pairs in QEMU: mean MG {mg_search:.6} \
         (plain {mg_plain:.6}), {lps:.0} LP solves, episode min {s0:.0} ms, median {smed:.0} ms, max {s1:.0} ms at 168 MHz",
        PlannerConfig::SEARCH
    );
    assert!(
        mg_search <= 0.0088,
        "int8 planner mean MG {mg_search} at M = 10 (target 0.0088)"
    );
    assert!(
        s1 <= 2000.0,
        "a planner episode took {s1:.0} ms at 168 MHz (budget 2 s)"
    );
    for (r, p) in got_search.iter().zip(&got[..np]) {
        assert_ne!(r.cut, SearchCut::Deadline, "request {}", r.id);
        assert!(
            r.mg_after <= p.mg_after * (1.0 + 1e-6),
            "request {}: search worse than plain",
            r.id
        );
    }
    // The deadline: in time, cut, and never worse than the plain policy's reply.
    for ((r, p), t) in got_late.iter().zip(&got[..3]).zip(late_ms) {
        eprintln!(
            "deadline {DEADLINE_MS} ms: request {} answered after {t:.0} ms ({} LP solves, cut {:?}), MG {:.6} (plain {:.6}, full search {:.6})",
            r.id, r.lp_solves, r.cut, r.mg_after, p.mg_after, got_search[(r.id - 500) as usize].mg_after
        );
        assert_eq!(r.status, Status::Ok);
        assert_eq!(r.cut, SearchCut::Deadline, "request {}", r.id);
        assert!(
            *t <= DEADLINE_MS as f64 + 30.0,
            "request {}: {t:.0} ms for a {DEADLINE_MS} ms deadline",
            r.id
        );
        assert!(
            r.mg_after <= p.mg_after * (1.0 + 1e-6),
            "request {}: worse than plain",
            r.id
        );
    }
}

#[test]
fn the_m5_agent_with_the_default_search_in_qemu() {
    let Some(inst) = real_instance_with_qemu() else {
        return;
    };
    let Some(image) = Image::build(
        &inst,
        &root().join("models/sapo-rl-m5.safetensors"),
        "real5",
    ) else {
        return;
    };
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let np = pairs.len();
    let mut reqs = Vec::new();
    for (i, p) in pairs.iter().enumerate() {
        reqs.push(search_request(
            600 + i as u32,
            StopRule::Count(5),
            &f32_psi(p),
            0,
        ));
    }
    let spec = StopRule::Spec { mg: 0.03, max: 18 };
    for (i, p) in pairs.iter().enumerate() {
        reqs.push(search_request(700 + i as u32, spec, &f32_psi(p), 0));
    }
    // The plain policy (W = 1, K = 1) in both modes: issue 11's figures on the controller.
    for (i, p) in pairs.iter().enumerate() {
        reqs.push(PlanRequest::new(800 + i as u32, StopRule::Count(5), 1, &f32_psi(p)).unwrap());
    }
    for (i, p) in pairs.iter().enumerate() {
        reqs.push(PlanRequest::new(900 + i as u32, spec, 1, &f32_psi(p)).unwrap());
    }
    let (got, console) = image.run(&reqs);
    image.check_against_desktop(&reqs, &got);
    let ms: Vec<f64> = episode_instructions(&console)
        .into_iter()
        .map(ms_at_168mhz)
        .collect();
    assert_eq!(
        ms.len(),
        reqs.len(),
        "one episode line per request:\n{console}"
    );
    let (m5, sp) = got[..2 * np].split_at(np);
    let (plain5, plain_sp) = got[2 * np..].split_at(np);
    let mg5 = mean(m5.iter().map(|r| r.mg_after as f64));
    let count = mean(sp.iter().map(|r| r.chosen.len() as f64));
    let plain_mg5 = mean(plain5.iter().map(|r| r.mg_after as f64));
    let plain_count = mean(plain_sp.iter().map(|r| r.chosen.len() as f64));
    let (t0, tmed, t1) = stats(&ms[..np]);
    let (u0, umed, u1) = stats(&ms[np..2 * np]);
    eprintln!(
        "M = 5 agent, plain policy (W = 1, K = 1) in QEMU: M = 5 mean MG {plain_mg5:.6}, spec 0.03 mean count {plain_count:.2}"
    );
    // Issue 11's figures for the plain int8 policy on the 30 test pairs: M = 5 <= 0.0240 (the
    // target; greedy 0.041457; measured 0.020675) and the spec-0.03 count <= 4.4 (the target;
    // measured 4.20, 126 actuators; greedy 5.40, exact 3.67), pinned at its measured value.
    assert!(plain_mg5 <= 0.0240, "plain int8 M = 5 mean MG {plain_mg5}");
    assert!(
        plain_count <= 4.2 + 1e-9,
        "plain int8 spec 0.03 mean count {plain_count} (target 4.4)"
    );
    assert!(
        plain_sp.iter().all(|r| r.mg_after <= 0.03 * (1.0 + 1e-6)),
        "every spec met by the plain policy"
    );
    eprintln!(
        "M = 5 agent, default search in QEMU: M = 5 mean MG {mg5:.6}, episode {t0:.0} / {tmed:.0} / {t1:.0} ms; \
         spec 0.03: mean count {count:.2}, episode {u0:.0} / {umed:.0} / {u1:.0} ms (min / median / max at 168 MHz)"
    );
    assert!(
        mg5 <= 0.0185,
        "int8 planner mean MG {mg5} at M = 5 (target 0.0185)"
    );
    assert!(count <= 3.9, "spec 0.03: mean count {count} (target 3.9)");
    assert!(
        sp.iter().all(|r| r.mg_after <= 0.03 * (1.0 + 1e-6)),
        "every spec met"
    );
    assert!(
        t1.max(u1) <= 2000.0,
        "a planner episode took {:.0} ms (budget 2 s)",
        t1.max(u1)
    );
    // The same image on UART0: the deepest requests, and the stack's peak.
    image.uart_closed_loop(&inst, StopRule::Count(5), &pairs[..6]);
}
