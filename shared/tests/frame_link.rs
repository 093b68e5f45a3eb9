//! Link framing and messages: COBS against the published examples, frames against exact bytes,
//! and a typed error for every malformed input.
#![allow(clippy::unwrap_used)]

use sapo_core::crc::crc32;
use sapo_core::wire::frame::{
    cobs_decode_in_place, cobs_encode, cobs_max_len, decode_frame, decode_msg, encode_frame,
    encode_msg, max_frame_len, Feed, FrameAccumulator, FrameError,
};
use sapo_core::wire::msg::{
    PlanReply, PlanRequest, Status, StopRule, REPLY_MAX_SIZE, REQUEST_MAX_SIZE,
};
use sapo_core::N_MAX;

fn enc(data: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; cobs_max_len(data.len())];
    let n = cobs_encode(data.iter().copied(), &mut out).unwrap();
    out.truncate(n);
    out
}

fn dec(data: &[u8]) -> Result<Vec<u8>, FrameError> {
    let mut b = data.to_vec();
    let n = cobs_decode_in_place(&mut b)?;
    b.truncate(n);
    Ok(b)
}

#[test]
fn cobs_matches_the_published_examples() {
    // The examples of the COBS paper / Wikipedia "Consistent Overhead Byte Stuffing".
    let cases: Vec<(Vec<u8>, Vec<u8>)> = vec![
        (vec![], vec![0x01]),
        (vec![0x00], vec![0x01, 0x01]),
        (vec![0x00, 0x00], vec![0x01, 0x01, 0x01]),
        (vec![0x00, 0x11, 0x00], vec![0x01, 0x02, 0x11, 0x01]),
        (
            vec![0x11, 0x22, 0x00, 0x33],
            vec![0x03, 0x11, 0x22, 0x02, 0x33],
        ),
        (
            vec![0x11, 0x22, 0x33, 0x44],
            vec![0x05, 0x11, 0x22, 0x33, 0x44],
        ),
        (
            vec![0x11, 0x00, 0x00, 0x00],
            vec![0x02, 0x11, 0x01, 0x01, 0x01],
        ),
        (
            (1..=0xFE).collect(),
            [vec![0xFF], (1..=0xFE).collect()].concat(),
        ),
        (
            (0..=0xFE).collect(),
            [vec![0x01, 0xFF], (1..=0xFE).collect()].concat(),
        ),
        (
            (1..=0xFF).collect(),
            [vec![0xFF], (1..=0xFE).collect(), vec![0x02, 0xFF]].concat(),
        ),
        (
            [(2..=0xFF).collect::<Vec<u8>>(), vec![0x00]].concat(),
            [vec![0xFF], (2..=0xFF).collect(), vec![0x01, 0x01]].concat(),
        ),
        (
            [(3..=0xFF).collect::<Vec<u8>>(), vec![0x00, 0x01]].concat(),
            [vec![0xFE], (3..=0xFF).collect(), vec![0x02, 0x01]].concat(),
        ),
    ];
    for (i, (raw, want)) in cases.iter().enumerate() {
        assert_eq!(&enc(raw), want, "encode case {i}");
        assert_eq!(&dec(want).unwrap(), raw, "decode case {i}");
        assert!(want.len() <= cobs_max_len(raw.len()));
    }
    // The non-canonical form with an empty group after a final full run also decodes.
    let mut long: Vec<u8> = [vec![0xFF], (1..=0xFE).collect()].concat();
    long.push(0x01);
    assert_eq!(dec(&long).unwrap(), (1..=0xFE).collect::<Vec<u8>>());
}

#[test]
fn cobs_round_trips_every_length_and_pattern() {
    let mut seed = 0x9E37_79B9u32;
    for len in 0..1200 {
        let data: Vec<u8> = (0..len)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                // Mostly non-zero with some zeros, so long runs occur.
                let b = (seed >> 24) as u8;
                if b < 8 {
                    0
                } else {
                    b
                }
            })
            .collect();
        let e = enc(&data);
        assert!(!e.contains(&0));
        assert!(e.len() <= cobs_max_len(len));
        assert_eq!(dec(&e).unwrap(), data, "len {len}");
    }
}

#[test]
fn a_frame_has_the_specified_bytes() {
    let payload = [0x11, 0x00, 0x22];
    let crc = crc32(&payload).to_le_bytes();
    let mut want = enc(&[&payload[..], &crc[..]].concat());
    want.push(0);
    let mut out = [0u8; 32];
    let n = encode_frame(&payload, &mut out).unwrap();
    assert_eq!(&out[..n], &want[..]);
    // Spelled out: COBS(11 00 22 c0 c1 c2 c3) with the CRC bytes non-zero here.
    assert!(crc.iter().all(|&b| b != 0));
    assert_eq!(&out[..3], &[0x02, 0x11, 0x06]);
    assert_eq!(&out[3..8], &[0x22, crc[0], crc[1], crc[2], crc[3]]);
    assert_eq!(out[8], 0);
    assert_eq!(n, 9);
}

#[test]
fn request_and_reply_round_trip_through_frames_exactly() {
    let psi: Vec<f32> = (0..354).map(|i| ((i as f32) * 0.37).sin() * 0.02).collect();
    let req =
        PlanRequest::new(0xDEAD_BEEF, StopRule::Spec { mg: 0.004, max: 12 }, 3, &psi).unwrap();
    let mut scratch = [0u8; REQUEST_MAX_SIZE];
    let mut out = [0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let n = encode_msg(&req, &mut scratch, &mut out).unwrap();
    // The payload spelled out: id varint, Spec = variant 1, f32, max, the search (check_top,
    // beam, swap, swap_top, lp_budget, deadline_us), len varint.
    let payload = postcard::to_slice(&req, &mut scratch).unwrap().to_vec();
    assert_eq!(&payload[..5], &[0xEF, 0xFD, 0xB6, 0xF5, 0x0D]);
    assert_eq!(payload[5], 1);
    assert_eq!(&payload[6..10], &0.004f32.to_le_bytes());
    // max, check_top, beam 1, swap Off, swap_top all, no budget (None), no deadline (None),
    // 354 = e2 02
    assert_eq!(&payload[10..19], &[12, 3, 1, 0, 0, 0, 0, 0xE2, 0x02]);
    assert_eq!(&payload[19..23], &psi[0].to_le_bytes());
    assert_eq!(payload.len(), 19 + 4 * 354);
    let back: PlanRequest = decode_msg(&mut out[..n]).unwrap();
    assert_eq!(back, req);

    let mut rep = PlanReply::error(7, Status::Ok, 0);
    rep.chosen.extend_from_slice(&[3, 17, 0]).unwrap();
    rep.forces
        .extend_from_slice(&[-412.5, 1000.0, 7.25])
        .unwrap();
    rep.mg_before = 0.031;
    rep.mg_after = 0.0042;
    let mut scratch = [0u8; REPLY_MAX_SIZE];
    let mut out = [0u8; max_frame_len(REPLY_MAX_SIZE)];
    let n = encode_msg(&rep, &mut scratch, &mut out).unwrap();
    let payload = postcard::to_slice(&rep, &mut scratch).unwrap().to_vec();
    assert_eq!(&payload[..7], &[7, 0, 0, 3, 3, 17, 0]);
    assert_eq!(payload[7], 3);
    assert_eq!(&payload[8..12], &(-412.5f32).to_le_bytes());
    let back: PlanReply = decode_msg(&mut out[..n]).unwrap();
    assert_eq!(back, rep);
}

#[test]
fn frame_sizes_come_from_postcard_max_size() {
    // n <= 512 f32: a request frame is about 2.1 KB.
    assert_eq!(
        max_frame_len(REQUEST_MAX_SIZE),
        REQUEST_MAX_SIZE + 4 + (REQUEST_MAX_SIZE + 4) / 254 + 2
    );
    assert!((2000..2200).contains(&max_frame_len(REQUEST_MAX_SIZE)));
    // A maximal request of a worst-case byte pattern fits its bound.
    let psi = [f32::from_bits(0x0101_0101); N_MAX];
    let req = PlanRequest::new(u32::MAX, StopRule::Spec { mg: 1.0, max: 18 }, 19, &psi).unwrap();
    let mut scratch = [0u8; REQUEST_MAX_SIZE];
    let mut out = [0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let n = encode_msg(&req, &mut scratch, &mut out).unwrap();
    assert!(n <= max_frame_len(REQUEST_MAX_SIZE));
    // One byte less of output is refused with a typed error, not a panic.
    let mut small = vec![0u8; n - 1];
    assert!(matches!(
        encode_msg(&req, &mut scratch, &mut small),
        Err(FrameError::BufferTooSmall(_))
    ));
    let mut tiny = [0u8; 10];
    assert!(matches!(
        encode_msg(&req, &mut tiny, &mut out),
        Err(FrameError::BufferTooSmall(_))
    ));
}

fn good_request_frame() -> Vec<u8> {
    let req = PlanRequest::new(42, StopRule::Count(10), 0, &[0.01, -0.02, 0.0, 0.5]).unwrap();
    let mut scratch = [0u8; REQUEST_MAX_SIZE];
    let mut out = [0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let n = encode_msg(&req, &mut scratch, &mut out).unwrap();
    out[..n].to_vec()
}

#[test]
fn malformed_frames_are_typed_errors() {
    let good = good_request_frame();
    let body = &good[..good.len() - 1];
    // Every single-bit flip of the body is rejected (CRC, COBS structure or zero byte).
    for i in 0..body.len() {
        for bit in 0..8 {
            let mut b = body.to_vec();
            b[i] ^= 1 << bit;
            let r = decode_msg::<PlanRequest>(&mut b);
            assert!(
                matches!(
                    r,
                    Err(FrameError::BadCrc(_, _)
                        | FrameError::ZeroByte(_)
                        | FrameError::Truncated
                        | FrameError::TooShort(_))
                ),
                "byte {i} bit {bit}: {r:?}"
            );
        }
    }
    // Truncated at every length.
    for cut in 0..body.len() {
        let mut b = body[..cut].to_vec();
        let r = decode_msg::<PlanRequest>(&mut b);
        assert!(r.is_err(), "cut {cut} decoded");
    }
    // A zero byte inside the frame.
    let mut b = body.to_vec();
    b[3] = 0;
    assert_eq!(decode_frame(&mut b).unwrap_err(), FrameError::ZeroByte(3));
    // Code pointing past the end.
    assert_eq!(
        decode_frame(&mut [0x05, 0x11, 0x22]).unwrap_err(),
        FrameError::Truncated
    );
    // Shorter than the CRC.
    assert_eq!(
        decode_frame(&mut [0x03, 0x11, 0x22]).unwrap_err(),
        FrameError::TooShort(2)
    );
    assert_eq!(decode_frame(&mut []).unwrap_err(), FrameError::TooShort(0));
    // A valid frame whose payload is not a request: wrong lengths inside the message.
    let mut out = [0u8; 64];
    let n = encode_frame(&[42, 0, 10, 0, 1, 0, 0, 0, 0, 9, 1, 2], &mut out).unwrap(); // psi says 9 floats, has 2 bytes
    assert_eq!(
        decode_msg::<PlanRequest>(&mut out[..n]).unwrap_err(),
        FrameError::Decode
    );
    let n = encode_frame(&[42, 7, 10, 0, 1, 0, 0, 0, 0, 0], &mut out).unwrap(); // stop variant 7
    assert_eq!(
        decode_msg::<PlanRequest>(&mut out[..n]).unwrap_err(),
        FrameError::Decode
    );
    let n = encode_frame(&[42, 0, 10, 0, 1, 0, 0, 0, 0, 0, 0xAA], &mut out).unwrap(); // one byte too many
    assert_eq!(
        decode_msg::<PlanRequest>(&mut out[..n]).unwrap_err(),
        FrameError::Trailing(1)
    );
    // psi longer than N_MAX: varint 513 = 81 04.
    let mut p = vec![42, 0, 10, 0, 1, 0, 0, 0, 0, 0x81, 0x04];
    p.extend(std::iter::repeat_n(0u8, 4 * 513));
    let mut out = vec![0u8; max_frame_len(p.len())];
    let n = encode_frame(&p, &mut out).unwrap();
    assert_eq!(
        decode_msg::<PlanRequest>(&mut out[..n]).unwrap_err(),
        FrameError::Decode
    );
}

#[test]
fn accumulator_splits_a_stream_and_drops_oversize_frames() {
    let good = good_request_frame();
    const CAP: usize = max_frame_len(REQUEST_MAX_SIZE);
    let mut acc: Box<FrameAccumulator<CAP>> = Box::default();
    // Stream: junk-free leading delimiters, a good frame, an oversize frame, a good frame,
    // a corrupted frame, then half a frame.
    let mut stream = vec![0, 0];
    stream.extend(&good);
    stream.extend(std::iter::repeat_n(0x55u8, CAP + 10));
    stream.push(0);
    stream.extend(&good);
    let mut bad = good.clone();
    // COBS: 02 2a 02 0a 02 01 01 01 01 | code 04 f0 f1 ...: bad[12] is a data byte of the
    // first float (bad[9] would be a COBS code).
    bad[12] ^= 0x40;
    stream.extend(&bad);
    stream.extend(&good[..5]);
    let mut results = Vec::new();
    let mut rest = &stream[..];
    loop {
        match acc.feed(rest) {
            Feed::Pending => break,
            Feed::Frame { consumed, frame } => {
                results.push(decode_msg::<PlanRequest>(frame).map(|r| r.id));
                rest = &rest[consumed..];
            }
            Feed::Oversize { consumed } => {
                results.push(Err(FrameError::Oversize));
                rest = &rest[consumed..];
            }
        }
    }
    assert_eq!(results.len(), 4);
    assert_eq!(results[0], Ok(42));
    assert_eq!(results[1], Err(FrameError::Oversize));
    assert_eq!(results[2], Ok(42));
    assert!(
        matches!(results[3], Err(FrameError::BadCrc(_, _))),
        "{:?} {:02x?}",
        results[3],
        &good
    );
    assert_eq!(acc.pending(), 5);
    // Byte-at-a-time feeding gives the same frame.
    let mut acc2: Box<FrameAccumulator<CAP>> = Box::default();
    let mut got = None;
    for &b in &good {
        if let Feed::Frame { frame, .. } = acc2.feed(&[b]) {
            got = Some(decode_msg::<PlanRequest>(frame).unwrap().id);
        }
    }
    assert_eq!(got, Some(42));
}
