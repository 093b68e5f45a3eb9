//! The controller state machine end to end over frames: planning, the bounds check, the
//! safety rule (every failure zeroes every actuator) and the link loop.
#![allow(clippy::unwrap_used)]

mod qnet_util;

use qnet_util::fixture;
use sapo_core::clock::{Clock, NoClock};
use sapo_core::controller::{
    ActuatorBank, ActuatorFault, Controller, ControllerError, ControllerMemory, Identity, Link,
    LinkError,
};
use sapo_core::model::blob::parse_qnet;
use sapo_core::net::qnet::Features;
use sapo_core::net::qpolicy::{QNetBuffers, QNetPolicy};
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, Stop};
use sapo_core::plan::policy::Greedy;
use sapo_core::plant::Plant;
use sapo_core::wire::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
use sapo_core::wire::msg::{
    Endpoint, InfoRequest, MeasureRequest, PlanEndpoint, PlanReply, PlanRequest, PolicyInfo, Reply,
    Request, Search, Status, StopRule, REPLY_MAX_SIZE, REQUEST_MAX_SIZE,
};
use sapo_core::M_MAX;

const N: usize = 40;
const M: usize = 6;

/// A smooth plant: actuator j pushes a bump centred at component 7 j.
fn plant_data() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut u = vec![0f32; N * M];
    for j in 0..M {
        for i in 0..N {
            let d = i as f32 - 7.0 * j as f32 - 2.0;
            u[j * N + i] = 2e-3 * (-d * d / 30.0).exp();
        }
    }
    let lo = (0..M).map(|j| -1000.0 + 100.0 * j as f32).collect();
    let hi = vec![1000.0f32; M];
    (u, lo, hi)
}

/// A gap three actuators can mostly close: `-U F*` for three non-zero forces plus a ripple.
fn psi() -> Vec<f32> {
    let (u, _, _) = plant_data();
    let f = [0.0f32, 400.0, 0.0, -350.0, 250.0, 0.0];
    (0..N)
        .map(|i| {
            -(0..M).map(|j| u[j * N + i] * f[j]).sum::<f32>() + 0.01 * ((i as f32) * 0.9).sin()
        })
        .collect()
}

/// Records commands; optionally refuses one actuator.
#[derive(Default)]
struct Bank {
    forces: [f32; M_MAX],
    commands: usize,
    zeroed: usize,
    faulty: Option<usize>,
}

impl ActuatorBank for Bank {
    fn command(&mut self, j: usize, f: f32) -> Result<(), ActuatorFault> {
        if Some(j) == self.faulty {
            return Err(ActuatorFault { actuator: j as u8 });
        }
        self.forces[j] = f;
        self.commands += 1;
        Ok(())
    }
    fn zero_all(&mut self) {
        self.forces = [0.0; M_MAX];
        self.zeroed += 1;
    }
}

/// A clock that advances by `step` ticks per reading.
struct Ticker {
    t: u64,
    step: u64,
}

impl Clock for Ticker {
    fn now(&mut self) -> u64 {
        self.t += self.step;
        self.t
    }
    fn ticks_per_us(&self) -> u64 {
        1
    }
}

fn request(id: u32, stop: StopRule, top: u8, psi: &[f32]) -> PlanRequest {
    PlanRequest::new(id, stop, top, psi).unwrap()
}

#[test]
fn greedy_controller_plans_checks_and_commands_every_actuator() {
    let (u, lo, hi) = plant_data();
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, None, &mut mem).unwrap();
    assert!(!c.has_qnet());
    let mut bank = Bank {
        forces: [123.0; M_MAX],
        ..Bank::default()
    };
    let psi = psi();
    let reply = c.handle_request(
        &request(5, StopRule::Count(3), 0, &psi),
        &mut bank,
        &mut NoClock,
    );
    assert_eq!(reply.status, Status::Ok);
    assert_eq!(reply.id, 5);
    assert_eq!(reply.chosen.len(), 3);
    // Every actuator commanded: chosen ones to their force, the rest (even stale 123s) to 0.
    assert_eq!(bank.commands, M);
    assert_eq!(bank.zeroed, 0);
    for j in 0..M {
        match reply.chosen.iter().position(|&e| e as usize == j) {
            Some(k) => assert_eq!(bank.forces[j], reply.forces[k]),
            None => assert_eq!(bank.forces[j], 0.0),
        }
    }
    for (k, &e) in reply.chosen.iter().enumerate() {
        let (l, h) = plant.bounds(e as usize);
        assert!(l <= reply.forces[k] && reply.forces[k] <= h);
    }
    // The same episode run directly gives the same plan and max gap.
    let mut ws = Box::new(EpisodeWorkspace::<f32>::new());
    let out = run_episode(&plant, &psi, Stop::Count(3), &mut Greedy, 0, &mut ws).unwrap();
    assert_eq!(out.set.as_slice(), reply.chosen.as_slice());
    let mut delta = vec![0f32; N];
    plant.apply(&psi, &bank.forces[..M], &mut delta);
    let mg = delta.iter().fold(0f32, |a, v| a.max(v.abs()));
    assert_eq!(mg, reply.mg_after);
    assert!((mg - out.mg).abs() <= 1e-5 * out.mg.max(1e-3));
    assert!(reply.mg_after < 0.5 * reply.mg_before);
    assert_eq!(
        reply.mg_before,
        psi.iter().fold(0f32, |a, v| a.max(v.abs()))
    );
    assert_eq!(c.stats().actuators, 3);
    assert!(c.stats().lp_solves >= 3);
}

#[test]
fn every_failure_zeroes_every_actuator() {
    let (u, lo, hi) = plant_data();
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, None, &mut mem).unwrap();
    let good = psi();
    let searching = |id, f: fn(&mut Search)| {
        let mut search = Search::plain(0);
        f(&mut search);
        request(id, StopRule::Count(2), 0, &good).with_search(search)
    };
    let cases: Vec<(PlanRequest, Status, u32)> = vec![
        (
            request(1, StopRule::Count(0), 0, &good),
            Status::BadRequest,
            0,
        ),
        (
            request(2, StopRule::Count(M as u8 + 1), 0, &good),
            Status::BadRequest,
            0,
        ),
        (
            request(
                3,
                StopRule::Spec {
                    mg: f32::NAN,
                    max: 2,
                },
                0,
                &good,
            ),
            Status::BadRequest,
            0,
        ),
        (
            request(4, StopRule::Spec { mg: 0.1, max: 0 }, 0, &good),
            Status::BadRequest,
            0,
        ),
        (
            request(5, StopRule::Count(2), 20, &good),
            Status::BadRequest,
            1,
        ),
        // The search setting, checked by the planner's one check (`PlannerConfig::check`).
        (searching(51, |s| s.beam = 0), Status::BadRequest, 2),
        (searching(52, |s| s.beam = 17), Status::BadRequest, 2),
        (searching(53, |s| s.swap_top = 2), Status::BadRequest, 2),
        (
            searching(54, |s| s.deadline_us = Some(0)),
            Status::BadRequest,
            2,
        ),
        (
            request(6, StopRule::Count(2), 0, &good[..N - 1]),
            Status::BadMeasurement,
            N as u32 - 1,
        ),
        (
            {
                let mut p = good.clone();
                p[17] = f32::INFINITY;
                request(7, StopRule::Count(2), 0, &p)
            },
            Status::BadMeasurement,
            17,
        ),
    ];
    for (req, status, detail) in cases {
        let mut bank = Bank {
            forces: [55.0; M_MAX],
            ..Bank::default()
        };
        let reply = c.handle_request(&req, &mut bank, &mut NoClock);
        assert_eq!(
            (reply.status, reply.detail, reply.id),
            (status, detail, req.id),
            "request {}",
            req.id
        );
        assert!(reply.chosen.is_empty() && reply.forces.is_empty());
        assert_eq!(bank.zeroed, 1, "request {}", req.id);
        assert_eq!(bank.commands, 0);
        assert!(bank.forces.iter().all(|&f| f == 0.0));
    }
    // An actuator fault part-way through the commands.
    let mut bank = Bank {
        faulty: Some(3),
        ..Bank::default()
    };
    let reply = c.handle_request(
        &request(8, StopRule::Count(3), 0, &good),
        &mut bank,
        &mut NoClock,
    );
    assert_eq!((reply.status, reply.detail), (Status::Actuator, 3));
    assert_eq!(bank.zeroed, 1);
    assert!(bank.forces.iter().all(|&f| f == 0.0));
    // A missed deadline: every clock reading advances 1 ms, the deadline is 1.5 ms.
    c.set_deadline_us(Some(1500));
    let mut bank = Bank::default();
    let mut clock = Ticker { t: 0, step: 1000 };
    let reply = c.handle_request(
        &request(9, StopRule::Count(4), 0, &good),
        &mut bank,
        &mut clock,
    );
    assert_eq!(reply.status, Status::Deadline);
    assert_eq!(bank.zeroed, 1);
    assert!(bank.forces.iter().all(|&f| f == 0.0));
    // A generous deadline is met.
    c.set_deadline_us(Some(1_000_000));
    let reply = c.handle_request(
        &request(10, StopRule::Count(4), 0, &good),
        &mut bank,
        &mut clock,
    );
    assert_eq!(reply.status, Status::Ok);
    assert!(c.stats().episode_ticks > 0 && c.stats().request_ticks >= c.stats().episode_ticks);
}

#[test]
fn spec_mode_stops_at_the_first_count_meeting_the_spec() {
    let (u, lo, hi) = plant_data();
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, None, &mut mem).unwrap();
    let psi = psi();
    let mut bank = Bank::default();
    let full = c.handle_request(
        &request(1, StopRule::Count(M as u8), 0, &psi),
        &mut bank,
        &mut NoClock,
    );
    let two = c.handle_request(
        &request(2, StopRule::Count(2), 0, &psi),
        &mut bank,
        &mut NoClock,
    );
    let spec = (two.mg_after + full.mg_after) / 2.0;
    let r = c.handle_request(
        &request(
            3,
            StopRule::Spec {
                mg: spec,
                max: M as u8,
            },
            0,
            &psi,
        ),
        &mut bank,
        &mut NoClock,
    );
    assert_eq!(r.status, Status::Ok);
    assert!(r.mg_after <= spec);
    assert!(r.chosen.len() > 2 && r.chosen.len() <= M);
}

/// A link over in-memory byte streams, delivering the input in small chunks.
struct MemLink {
    input: Vec<u8>,
    pos: usize,
    chunk: usize,
    output: Vec<u8>,
}

impl Link for MemLink {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let n = self.chunk.min(buf.len()).min(self.input.len() - self.pos);
        buf[..n].copy_from_slice(&self.input[self.pos..self.pos + n]);
        self.pos += n;
        n
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.output.extend_from_slice(bytes);
        Ok(())
    }
}

fn frame_of(req: &PlanRequest) -> Vec<u8> {
    let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
    let mut out = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let n = encode_msg(&Request::Plan(req.clone()), &mut scratch, &mut out).unwrap();
    out.truncate(n);
    out
}

fn replies_of(bytes: &[u8]) -> Vec<PlanReply> {
    let mut acc: Box<FrameAccumulator<{ max_frame_len(REPLY_MAX_SIZE) }>> = Box::default();
    let mut rest = bytes;
    let mut out = Vec::new();
    while let Feed::Frame { consumed, frame } = acc.feed(rest) {
        out.push(PlanEndpoint::reply(decode_msg::<Reply>(frame).unwrap()).unwrap());
        rest = &rest[consumed..];
    }
    out
}

#[test]
fn the_link_loop_answers_every_frame_in_order() {
    let fx = fixture(N, M, 16, 16, Features::Paper, 5);
    let q = parse_qnet(&fx.blob).unwrap();
    let (u, _, _) = plant_data();
    // The fixture's bounds are +-1000.
    let plant = Plant::new(N, M, &u, &[-1000.0; M], &[1000.0; M]).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, Some(q), &mut mem).unwrap();
    assert!(c.has_qnet());
    let psi = psi();
    let mut input = vec![0u8];
    input.extend(frame_of(&request(1, StopRule::Count(2), 1, &psi)));
    input.extend([0x13, 0x37, 0x42, 0x00]); // garbage frame
    input.extend(frame_of(&request(2, StopRule::Count(3), 2, &psi)));
    let mut bad = frame_of(&request(3, StopRule::Count(3), 1, &psi));
    bad[10] ^= 0x01;
    input.extend(bad);
    input.extend(frame_of(&request(4, StopRule::Count(9), 1, &psi)));
    let mut link = MemLink {
        input,
        pos: 0,
        chunk: 7,
        output: Vec::new(),
    };
    let mut bank = Bank::default();
    let mut seen = Vec::new();
    let n = c
        .poll(&mut link, &mut bank, &mut NoClock, |r, _, b| {
            let r = PlanEndpoint::reply(r.clone()).unwrap();
            seen.push((r.id, r.status, b.zeroed))
        })
        .unwrap();
    assert_eq!(n, 5);
    let replies = replies_of(&link.output);
    let got: Vec<(u32, Status)> = replies.iter().map(|r| (r.id, r.status)).collect();
    assert_eq!(
        got,
        vec![
            (1, Status::Ok),
            (0, Status::BadFrame),
            (2, Status::Ok),
            (0, Status::BadFrame),
            (4, Status::BadRequest)
        ]
    );
    assert_eq!(seen.len(), 5);
    assert_eq!(seen[1].2, 1, "a bad frame zeroes the bank");
    // The int8 controller's plan is the int8 policy's episode.
    let mut bufs = Box::new(QNetBuffers::<f32>::new());
    let mut policy = QNetPolicy::new(q, &plant, &mut bufs).unwrap();
    let mut ws = Box::new(EpisodeWorkspace::<f32>::new());
    let out = run_episode(&plant, &psi, Stop::Count(2), &mut policy, 1, &mut ws).unwrap();
    assert_eq!(out.set.as_slice(), replies[0].chosen.as_slice());
    // check_top 2 LP-checks two candidates per step.
    assert_eq!(replies[2].chosen.len(), 3);
}

#[test]
fn weights_for_another_plant_are_refused() {
    let fx = fixture(N, M, 8, 8, Features::Paper, 6);
    let q = parse_qnet(&fx.blob).unwrap();
    let (u, lo, hi) = plant_data();
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    // The fixture's bounds are +-1000, this plant's lower bounds differ.
    assert!(Controller::new(plant, Some(q), &mut mem).is_err());
    let plant5 = Plant::new(
        N,
        M - 1,
        &u[..N * (M - 1)],
        &[-1000.0; M - 1],
        &[1000.0; M - 1],
    )
    .unwrap();
    assert!(Controller::new(plant5, Some(q), &mut mem).is_err());
}

#[test]
fn weights_bound_to_another_surrogate_are_refused_and_info_names_the_model() {
    let fx = fixture(N, M, 16, 16, Features::Paper, 5);
    let q = parse_qnet(&fx.blob).unwrap();
    let (u, _, _) = plant_data();
    let plant = Plant::new(N, M, &u, &[-1000.0; M], &[1000.0; M]).unwrap();
    let id = Identity {
        version: (0, 1, 0),
        plant: 0xAA,
        weights: 0xBB,
        weights_plant: 0xCC,
    };
    let mut mem = Box::new(ControllerMemory::new());
    let e = Controller::new_bound(plant, Some(q), &mut mem, id).unwrap_err();
    assert_eq!(
        e,
        ControllerError::PlantMismatch {
            weights: 0xCC,
            plant: 0xAA
        }
    );
    assert_eq!(
        e.to_string(),
        "controller: weights exported for plant 00000000000000cc, surrogate is plant 00000000000000aa"
    );
    // Greedy (no weights) has nothing to bind.
    assert!(Controller::new_bound(plant, None, &mut mem, id).is_ok());
    // Bound weights boot, and an info request over the link names the model and commands
    // nothing.
    let id = Identity {
        weights_plant: 0xAA,
        ..id
    };
    let mut c = Controller::new_bound(plant, Some(q), &mut mem, id).unwrap();
    let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
    let mut frame = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let n = encode_msg(
        &Request::Info(InfoRequest { id: 77 }),
        &mut scratch,
        &mut frame,
    )
    .unwrap();
    let mut link = MemLink {
        input: frame[..n].to_vec(),
        pos: 0,
        chunk: 5,
        output: Vec::new(),
    };
    let mut bank = Bank::default();
    assert_eq!(
        c.poll(&mut link, &mut bank, &mut NoClock, |_, _, _| {}),
        Ok(1)
    );
    assert_eq!((bank.commands, bank.zeroed), (0, 0));
    let mut acc: Box<FrameAccumulator<{ max_frame_len(REPLY_MAX_SIZE) }>> = Box::default();
    let Feed::Frame { frame, .. } = acc.feed(&link.output) else {
        panic!("no reply frame")
    };
    let Reply::Info(info) = decode_msg::<Reply>(frame).unwrap() else {
        panic!("not an info reply")
    };
    assert_eq!(info.id, 77);
    assert_eq!(
        (info.version, info.n, info.m),
        ((0, 1, 0), N as u16, M as u8)
    );
    assert_eq!(info.lo.as_slice(), &[-1000.0; M]);
    assert_eq!(info.hi.as_slice(), &[1000.0; M]);
    assert_eq!(
        info.policy,
        PolicyInfo::QNet {
            features: 0,
            hidden: (16, 16)
        }
    );
    assert_eq!(
        (info.plant, info.weights, info.weights_plant),
        (0xAA, 0xBB, 0xAA)
    );
}

#[test]
fn a_measurement_flags_a_dead_actuator_and_the_re_plan_goes_without_it() {
    let (u, _, _) = plant_data();
    let plant = Plant::new(N, M, &u, &[-1000.0; M], &[1000.0; M]).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut c = Controller::new(plant, None, &mut mem).unwrap();
    let psi = psi();
    let mut bank = Bank::default();
    let plan = c.handle_request(
        &request(5, StopRule::Count(3), 0, &psi),
        &mut bank,
        &mut NoClock,
    );
    assert_eq!(plan.status, Status::Ok);
    // The measurement of an unknown plan is refused and zeroes the bank.
    let meas = |id: u32, plan: u32, g: &[f32]| MeasureRequest {
        id,
        plan,
        psi: heapless::Vec::from_slice(g).unwrap(),
    };
    let r = c.handle_measure(&meas(6, 99, &psi), &mut Bank::default(), &mut NoClock);
    assert_eq!((r.status, r.detail), (Status::BadRequest, 2));
    let plan = c.handle_request(
        &request(5, StopRule::Count(3), 0, &psi),
        &mut bank,
        &mut NoClock,
    );
    // The plant as delivered: the plan's first actuator is dead.
    let dead = plan.chosen[0] as usize;
    let mut after = psi.clone();
    for (&e, &f) in plan.chosen.iter().zip(&plan.forces) {
        if e as usize != dead {
            for i in 0..N {
                after[i] += u[e as usize * N + i] * f;
            }
        }
    }
    let r = c.handle_measure(&meas(7, 5, &after), &mut bank, &mut NoClock);
    assert_eq!(r.status, Status::Ok);
    assert_eq!(r.flagged.as_slice(), &[dead as u8]);
    assert!(
        r.delivered[0].abs() < 1.0,
        "a dead actuator delivers ~0: {:?}",
        r.delivered
    );
    let re = r.replan.unwrap();
    assert_eq!(re.status, Status::Ok);
    assert_eq!(re.id, 7);
    assert_eq!(re.chosen.len(), 3);
    assert!(!re.chosen.contains(&(dead as u8)));
    assert_eq!(
        bank.forces[dead], 0.0,
        "the dead actuator is commanded to zero"
    );
    // A measurement that matches the re-plan's prediction flags nothing.
    let mut after2 = psi.clone();
    for (&e, &f) in re.chosen.iter().zip(&re.forces) {
        for i in 0..N {
            after2[i] += u[e as usize * N + i] * f;
        }
    }
    let r2 = c.handle_measure(&meas(8, 7, &after2), &mut bank, &mut NoClock);
    assert_eq!(r2.status, Status::Ok);
    assert!(r2.flagged.is_empty(), "{:?}", r2.flagged);
    assert!(r2.replan.is_none());
    // A NaN in the measurement: refused, every actuator at zero.
    after2[3] = f32::NAN;
    let z = bank.zeroed;
    let r3 = c.handle_measure(&meas(9, 7, &after2), &mut bank, &mut NoClock);
    assert_eq!((r3.status, r3.detail), (Status::BadMeasurement, 3));
    assert_eq!(bank.zeroed, z + 1);
}
