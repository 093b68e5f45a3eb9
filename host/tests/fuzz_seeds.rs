//! The seed corpora of the fuzz targets (`fuzz/seeds/<target>/`), written from the formats of
//! this build: real request and reply frames for the frame decoder and both controller targets
//! (plan requests with every stop rule and search option, measure and info requests, for the
//! plant each target loads), and, for the blob parser, the weight and surrogate blobs given in
//! env `SAPO_FUZZ_BLOBS` (a directory; `fuzz/make-seeds.sh` exports them with `sapo export`)
//! plus the committed firmware model.
//!
//! Ignored by default (it writes into the source tree): `fuzz/make-seeds.sh` runs it. Re-run it
//! whenever a format changes (a blob version, a message field), then commit `fuzz/seeds/`.
#![allow(clippy::unwrap_used)]

use sapo_core::model::blob::parse_surrogate;
use sapo_core::plan::planner::Swap;
use sapo_core::wire::frame::{encode_msg, max_frame_len};
use sapo_core::wire::msg::{
    InfoRequest, MeasureRequest, PlanRequest, Reply, Request, StopRule, REPLY_MAX_SIZE,
    REQUEST_MAX_SIZE,
};
use std::path::{Path, PathBuf};

fn frame_of<T: serde::Serialize>(msg: &T, max: usize) -> Vec<u8> {
    let mut scratch = vec![0u8; max];
    let mut out = vec![0u8; max_frame_len(max)];
    let n = encode_msg(msg, &mut scratch, &mut out).unwrap();
    out.truncate(n);
    out
}

fn payload_of<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    postcard::to_allocvec(msg).unwrap()
}

fn plan(id: u32, stop: StopRule, check_top: u8, beam: u8, swap: Swap, psi: &[f32]) -> Request {
    let mut p = PlanRequest::new(id, stop, check_top, psi).unwrap();
    p.search.beam = beam;
    p.search.swap = swap;
    Request::Plan(p)
}

/// Requests for a plant with `n` gap components and `m` actuators, from the gaps `psis`.
fn requests(n: usize, m: usize, psis: &[Vec<f32>]) -> Vec<(String, Vec<Request>)> {
    let mut out = Vec::new();
    let mm = m as u8;
    out.push((
        "info".to_string(),
        vec![Request::Info(InfoRequest { id: 1 })],
    ));
    for (q, psi) in psis.iter().enumerate() {
        assert_eq!(psi.len(), n);
        let id = 10 + q as u32;
        let stop_n = StopRule::Count(mm.min(if q % 2 == 0 { 5 } else { 10 }));
        let spec = StopRule::Spec { mg: 0.03, max: mm };
        out.push((
            format!("plan-count-{q}"),
            vec![plan(id, stop_n, 1, 1, Swap::Off, psi)],
        ));
        out.push((
            format!("plan-spec-top3-{q}"),
            vec![plan(id, spec, 3, 1, Swap::Off, psi)],
        ));
        out.push((
            format!("plan-beam-swap-{q}"),
            vec![plan(id, stop_n, 2, 4, Swap::Best, psi)],
        ));
        // A plan, then the measurement of its outcome (the gap a little off), then info.
        let measured: Vec<f32> = psi.iter().map(|v| 0.1 * v).collect();
        let meas = Request::Measure(MeasureRequest {
            id: id + 100,
            plan: id,
            psi: heapless::Vec::from_slice(&measured).unwrap(),
        });
        out.push((
            format!("plan-measure-{q}"),
            vec![
                plan(id, stop_n, 1, 1, Swap::First, psi),
                meas,
                Request::Info(InfoRequest { id: 2 }),
            ],
        ));
    }
    out
}

/// Writes one target's seeds: each request sequence as a frame stream (a leading 0x00 keeps
/// the targets' "odd first byte" switch off) and its first message as `0x01 || payload`.
fn write_requests(dir: &Path, seqs: &[(String, Vec<Request>)]) {
    std::fs::create_dir_all(dir).unwrap();
    for (name, reqs) in seqs {
        let mut stream = vec![0u8];
        for r in reqs {
            stream.extend(frame_of(r, REQUEST_MAX_SIZE));
        }
        std::fs::write(dir.join(format!("{name}.frames")), &stream).unwrap();
        let mut p = vec![1u8];
        p.extend(payload_of(&reqs[0]));
        std::fs::write(dir.join(format!("{name}.payload")), &p).unwrap();
    }
}

#[test]
#[ignore = "writes fuzz/seeds/ (run by fuzz/make-seeds.sh)"]
fn write_fuzz_seeds() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let seeds = std::env::var_os("SAPO_FUZZ_SEEDS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("fuzz/seeds"));
    // controller_net: the committed firmware model (built-in fuselage, seed 2024).
    let sur = std::fs::read(root.join("firmware/model/surrogate.bin")).unwrap();
    let store = sapo_core::model::blob::AlignedBlob::from_bytes(&sur);
    let aligned = store.as_bytes();
    let sv = parse_surrogate(aligned).unwrap();
    let (n, m) = (sv.n(), sv.m());
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    assert_eq!(
        (inst.surrogate.n, inst.surrogate.m),
        (n, m),
        "the firmware model is the built-in fuselage"
    );
    let psis: Vec<Vec<f32>> = inst
        .pairs_of(Some(sapo::Split::Train))
        .iter()
        .take(3)
        .map(|p| p.psi.iter().map(|&v| v as f32).collect())
        .collect();
    let net_seqs = requests(n, m, &psis);
    write_requests(&seeds.join("controller_net"), &net_seqs);
    // controller_frame: its 8 x 4 greedy plant.
    let small: Vec<Vec<f32>> = (0..2)
        .map(|q| (0..8).map(|i| 0.3 * ((i + q) as f32 * 0.7).sin()).collect())
        .collect();
    let small_seqs = requests(8, 4, &small);
    write_requests(&seeds.join("controller_frame"), &small_seqs);
    // frame_decode: request and reply frames.
    let fd = seeds.join("frame_decode");
    std::fs::create_dir_all(&fd).unwrap();
    for (tag, seqs) in [("net", &net_seqs), ("small", &small_seqs)] {
        for (name, reqs) in seqs.iter().take(5) {
            std::fs::write(
                fd.join(format!("{tag}-{name}.req")),
                frame_of(&reqs[0], REQUEST_MAX_SIZE),
            )
            .unwrap();
        }
    }
    let reply = Reply::Plan(sapo_core::wire::msg::PlanReply::error(
        7,
        sapo_core::wire::msg::Status::BadFrame,
        0,
    ));
    std::fs::write(
        fd.join("reply-plan-error"),
        frame_of(&reply, REPLY_MAX_SIZE),
    )
    .unwrap();
    // blob_parse: the committed model and the exported blobs.
    let bp = seeds.join("blob_parse");
    std::fs::create_dir_all(&bp).unwrap();
    std::fs::write(bp.join("firmware-surrogate.bin"), &sur).unwrap();
    std::fs::write(
        bp.join("firmware-weights.bin"),
        std::fs::read(root.join("firmware/model/weights.bin")).unwrap(),
    )
    .unwrap();
    if let Some(dir) = std::env::var_os("SAPO_FUZZ_BLOBS") {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "bin") {
                std::fs::copy(&p, bp.join(p.file_name().unwrap())).unwrap();
            }
        }
    }
    eprintln!("fuzz seeds written under {}", seeds.display());
}
