//! `sapo controller --socket ... plan` against the core's controller served on a unix socket
//! in this process (greedy on the built-in model, no QEMU): the plan requests carry exactly
//! the search setting `sapo eval` builds from the same options (one definition,
//! `sapo::args::SearchArgs`), and the options greedy refuses are refused before any request.
#![allow(clippy::unwrap_used)]

mod common;

use sapo_core::controller::{ActuatorBank, ActuatorFault, Controller, ControllerMemory, Identity};
use sapo_core::controller::{Link, LinkError};
use sapo_core::plan::planner::PlannerConfig;
use sapo_core::wire::msg::{Request, Search};
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::sync::mpsc;

struct Bank;
impl ActuatorBank for Bank {
    fn command(&mut self, _: usize, _: f32) -> Result<(), ActuatorFault> {
        Ok(())
    }
    fn zero_all(&mut self) {}
}

/// The socket as the controller's link; `eof` once the host hangs up.
struct SocketLink {
    s: UnixStream,
    eof: bool,
}
impl Link for SocketLink {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        match self.s.read(buf) {
            Ok(0) | Err(_) => {
                self.eof = true;
                0
            }
            Ok(k) => k,
        }
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.s.write_all(bytes).map_err(|_| LinkError)
    }
}

/// Serves one connection with a greedy controller for the built-in model; sends every request
/// it answered.
fn serve(listener: UnixListener, tx: mpsc::Sender<Request>) {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let u = s.u_f32();
    let lo: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let plant = sapo_core::plant::Plant::new(s.n, s.m, &u, &lo, &hi).unwrap();
    let id = Identity {
        plant: sapo::agent::plant_fingerprint(s).unwrap(),
        ..Identity::default()
    };
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = Controller::new_bound(plant, None, &mut mem, id).unwrap();
    let (stream, _) = listener.accept().unwrap();
    let mut link = SocketLink {
        s: stream,
        eof: false,
    };
    // The requests as the controller read them (a copy of the bytes, framed again here).
    let mut clock = sapo_core::clock::NoClock;
    let mut acc: Box<sapo_core::wire::frame::FrameAccumulator<4096>> = Box::default();
    while !link.eof {
        let mut seen = Vec::new();
        let mut tap = Tap {
            inner: &mut link,
            seen: &mut seen,
        };
        ctrl.poll(&mut tap, &mut Bank, &mut clock, |_, _, _| {})
            .unwrap();
        let mut rest = &seen[..];
        while let sapo_core::wire::frame::Feed::Frame { consumed, frame } = acc.feed(rest) {
            let r: Request = sapo_core::wire::frame::decode_msg(frame).unwrap();
            let _ = tx.send(r);
            rest = &rest[consumed..];
        }
    }
}

/// A link that records the bytes the controller read.
struct Tap<'a> {
    inner: &'a mut SocketLink,
    seen: &'a mut Vec<u8>,
}
impl Link for Tap<'_> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let k = self.inner.read(buf);
        self.seen.extend_from_slice(&buf[..k]);
        k
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError> {
        self.inner.write(bytes)
    }
}

/// `(exit code, stderr, every request the controller answered)` of `sapo controller --socket
/// plan -M 3 ARGS` on the first test pair of the built-in model.
fn plan_with(args: &[&str]) -> (i32, String, Vec<Request>) {
    let dir = std::env::temp_dir().join(format!(
        "sapo-ctl-sock-{}-{}",
        std::process::id(),
        args.join("_").replace(['-', ' '], "")
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let sock = dir.join("uart.sock");
    let _ = std::fs::remove_file(&sock);
    let listener = UnixListener::bind(&sock).unwrap();
    let (tx, rx) = mpsc::channel();
    let server = std::thread::spawn(move || serve(listener, tx));
    let out = common::sapo_command()
        .args(["controller", "--socket"])
        .arg(&sock)
        .args(["--timeout", "20", "plan", "-M", "3", "--quiet"])
        .args(args)
        .output()
        .unwrap();
    // A refusal before the link is opened leaves the server waiting: hang up on it.
    let _ = UnixStream::connect(&sock);
    server.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        rx.try_iter().collect(),
    )
}

fn searches(reqs: &[Request]) -> Vec<Search> {
    reqs.iter()
        .filter_map(|r| match r {
            Request::Plan(p) => Some(p.search),
            _ => None,
        })
        .collect()
}

#[test]
fn controller_plan_sends_the_search_of_sapo_eval() {
    // On cfc0f69 `sapo controller plan` could only send `PlanRequest::new` (check_top alone).
    let (code, err, reqs) = plan_with(&[]);
    assert_eq!(code, 0, "{err}");
    let s = searches(&reqs);
    assert!(!s.is_empty() && matches!(reqs[0], Request::Info(_)));
    let plain = Search::try_from(PlannerConfig::plain(false)).unwrap();
    assert!(s.iter().all(|&x| x == plain), "{s:?}");

    let (code, err, reqs) = plan_with(&["--search", "--lp-budget", "0", "--deadline-ms", "2.5"]);
    assert_eq!(code, 0, "{err}");
    let want = Search::try_from(PlannerConfig {
        lp_budget: Some(0),
        deadline_us: Some(2500),
        ..PlannerConfig::search(false)
    })
    .unwrap();
    let s = searches(&reqs);
    assert!(!s.is_empty() && s.iter().all(|&x| x == want), "{s:?}");
}

#[test]
fn controller_plan_refuses_what_greedy_cannot_honour_before_planning() {
    for (args, needle) in [
        (
            &["--check-top", "3"][..],
            "--check-top does not apply to greedy",
        ),
        (
            &["--swap", "--swap-top", "2"][..],
            "--swap-top does not apply to greedy",
        ),
    ] {
        let (code, err, reqs) = plan_with(args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(searches(&reqs).is_empty(), "{args:?}: a plan was requested");
    }
}

#[test]
fn a_reply_of_another_endpoint_is_a_typed_error_naming_both() {
    // A controller without a usable model answers every request with a plan reply `no model`
    // (firmware/src/boot.rs): the typed client names the endpoint asked and what came.
    use sapo_core::wire::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
    use sapo_core::wire::msg::{PlanReply, Reply, Status, REPLY_MAX_SIZE};
    let dir = std::env::temp_dir().join(format!("sapo-ctl-nomodel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sock = dir.join("uart.sock");
    let _ = std::fs::remove_file(&sock);
    let listener = UnixListener::bind(&sock).unwrap();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        let mut acc: Box<FrameAccumulator<4096>> = Box::default();
        let mut buf = [0u8; 256];
        loop {
            let k = match s.read(&mut buf) {
                Ok(0) | Err(_) => return,
                Ok(k) => k,
            };
            let mut rest = &buf[..k];
            while let Feed::Frame { consumed, frame } = acc.feed(rest) {
                let req: Request = decode_msg(frame).unwrap();
                rest = &rest[consumed..];
                let reply = Reply::Plan(PlanReply::error(req.id(), Status::NoModel, 0));
                let mut enc = [0u8; REPLY_MAX_SIZE];
                let mut out = [0u8; max_frame_len(REPLY_MAX_SIZE)];
                let n = encode_msg(&reply, &mut enc, &mut out).unwrap();
                s.write_all(&out[..n]).unwrap();
            }
        }
    });
    let out = common::sapo_command()
        .args(["controller", "--socket"])
        .arg(&sock)
        .args(["--timeout", "20", "info"])
        .output()
        .unwrap();
    server.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the controller answered info with status `no model` in a plan reply"),
        "{err}"
    );
}
