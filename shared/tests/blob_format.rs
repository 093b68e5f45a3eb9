//! The weight blob (`SAPQ`) and surrogate blob (`SAPU`) against their specification in
//! `sapo_core::model::blob`: exact bytes of a hand-assembled blob, zero-copy parsing, and a typed
//! rejection for every kind of malformed input.
#![allow(clippy::unwrap_used)]

mod qnet_util;

use qnet_util::fixture;
use sapo_core::crc::crc32;
use sapo_core::model::blob::{
    encode_qnet, encode_surrogate, parse_qnet, parse_surrogate, surrogate_blob_len, BlobError,
    Bytes, LayerWire, QNetWire, HEADER_LEN,
};
use sapo_core::net::qnet::{Features, QScratch};

/// A tiny network: n = 2, m = 1, in_dim = 4 -> 2 -> 1 -> 1.
struct Tiny {
    l1: [Vec<u8>; 5],
    l2: [Vec<u8>; 5],
    l3: [Vec<u8>; 5],
}

fn tiny() -> Tiny {
    let f = |v: f32| v.to_le_bytes();
    let i = |v: i32| v.to_le_bytes();
    Tiny {
        l1: [
            vec![1, 2, 3, 4, 0xFF, 0xFE, 0xFD, 0x81], // 1 2 3 4 / -1 -2 -3 -127
            [f(0.5), f(0.25)].concat(),
            [i(10), i(-10)].concat(),
            [i(1 << 30), i(0x5000_0000)].concat(),
            vec![0, 0xFF], // shifts 0, -1
        ],
        l2: [
            vec![7, 0xF9],
            f(1.0).to_vec(),
            i(300).to_vec(),
            i(1 << 30).to_vec(),
            vec![0xFE],
        ],
        l3: [vec![100], f(2.0).to_vec(), i(-5).to_vec(), vec![], vec![]],
    }
}

fn l5(b: &[Vec<u8>; 5]) -> [&[u8]; 5] {
    [&b[0], &b[1], &b[2], &b[3], &b[4]]
}

fn mk(
    out: u16,
    inp: u16,
    s_in: f32,
    zp_in: i8,
    s_out: f32,
    zp_out: i8,
    b: [&[u8]; 5],
) -> LayerWire<'_> {
    LayerWire {
        out_dim: out,
        in_dim: inp,
        s_in,
        zp_in,
        s_out,
        zp_out,
        weights: Bytes(b[0]),
        w_scale: Bytes(b[1]),
        bias: Bytes(b[2]),
        mult: Bytes(b[3]),
        shift: Bytes(b[4]),
    }
}

fn tiny_wire(t: &Tiny) -> QNetWire<'_> {
    let l = l5;
    QNetWire {
        n: 2,
        m: 1,
        features: 0,
        in_dim: 4,
        lo: heapless::Vec::from_slice(&[-1000.0]).unwrap(),
        hi: heapless::Vec::from_slice(&[1000.0]).unwrap(),
        input_scale: heapless::Vec::from_slice(&[0.01, 0.02]).unwrap(),
        block_mult: heapless::Vec::from_slice(&[(1 << 30, 1), (1 << 30, 2)]).unwrap(),
        enc1: mk(2, 4, 0.01, 0, 0.1, 0, l(&t.l1)),
        enc2: mk(1, 2, 0.1, 0, 0.2, 0, l(&t.l2)),
        adv: mk(1, 1, 0.2, 0, 0.0, 0, l(&t.l3)),
        out_scale: 0.4,
        plant: 0x0123_4567_89AB_CDEF,
        duals: 0.0,
    }
}

/// The payload assembled by hand from the wire-format table in the module docs.
fn tiny_payload_by_hand(t: &Tiny) -> Vec<u8> {
    let mut p = vec![
        0x02, // n = 2 (varint)
        0x01, // m = 1 (u8)
        0x00, // features = paper
        0x04, // in_dim = 4 (varint)
        0x01, // lo: 1 value
    ];
    p.extend((-1000.0f32).to_le_bytes());
    p.push(0x01);
    p.extend(1000.0f32.to_le_bytes());
    p.push(0x02); // input_scale: 2 values
    p.extend(0.01f32.to_le_bytes());
    p.extend(0.02f32.to_le_bytes());
    p.push(0x02); // block_mult: 2 pairs of (zigzag varint i32, i8)
                  // 1 << 30 zigzag = 1 << 31 = varint 80 80 80 80 08
    p.extend([0x80, 0x80, 0x80, 0x80, 0x08, 0x01]);
    p.extend([0x80, 0x80, 0x80, 0x80, 0x08, 0x02]);
    let layer = |p: &mut Vec<u8>,
                 out: u8,
                 inp: u8,
                 s_in: f32,
                 zp_in: i8,
                 s_out: f32,
                 zp_out: i8,
                 b: &[Vec<u8>; 5]| {
        p.push(out); // varint u16 < 128
        p.push(inp);
        p.extend(s_in.to_le_bytes());
        p.push(zp_in as u8);
        p.extend(s_out.to_le_bytes());
        p.push(zp_out as u8);
        for s in b {
            p.push(s.len() as u8); // varint length < 128
            p.extend(s);
        }
    };
    layer(&mut p, 2, 4, 0.01, 0, 0.1, 0, &t.l1);
    layer(&mut p, 1, 2, 0.1, 0, 0.2, 0, &t.l2);
    layer(&mut p, 1, 1, 0.2, 0, 0.0, 0, &t.l3);
    p.extend(0.4f32.to_le_bytes());
    // plant = 0x0123456789ABCDEF as a LEB128 varint (7 bits per byte, low first).
    p.extend([0xEF, 0x9B, 0xAF, 0xCD, 0xF8, 0xAC, 0xD1, 0x91, 0x01]);
    // duals weight (v4), f32 LE.
    p.extend(0.0f32.to_le_bytes());
    p
}

/// A v3 blob (no duals field) with the given payload.
fn v3_blob(payload: &[u8]) -> Vec<u8> {
    let mut b = b"SAPQ".to_vec();
    b.extend(3u16.to_le_bytes());
    b.extend([0, 0]);
    b.extend((payload.len() as u32).to_le_bytes());
    b.extend(crc32(payload).to_le_bytes());
    b.extend(payload);
    b
}

#[test]
fn tiny_blob_has_the_specified_bytes() {
    let t = tiny();
    let wire = tiny_wire(&t);
    let mut buf = [0u8; 512];
    let len = encode_qnet(&wire, &mut buf).unwrap();
    let payload = tiny_payload_by_hand(&t);
    assert_eq!(&buf[HEADER_LEN..len], &payload[..]);
    assert_eq!(&buf[0..4], b"SAPQ");
    assert_eq!(&buf[4..6], &[4, 0]);
    assert_eq!(&buf[6..8], &[0, 0]);
    assert_eq!(&buf[8..12], &(payload.len() as u32).to_le_bytes());
    assert_eq!(&buf[12..16], &crc32(&payload).to_le_bytes());
    // And it parses back to the same figures, with the plant it is bound to.
    let (_, bound) = sapo_core::model::blob::parse_qnet_bound(&buf[..len]).unwrap();
    assert_eq!(bound, 0x0123_4567_89AB_CDEF);
    let q = parse_qnet(&buf[..len]).unwrap();
    assert_eq!((q.n(), q.m(), q.in_dim(), q.hidden()), (2, 1, 4, (2, 1)));
    assert_eq!(q.features(), Features::Paper);
    assert_eq!(q.bounds(0), (-1000.0, 1000.0));
    let [l1, l2, l3] = q.layers();
    assert_eq!(l1.weights(), &[1, 2, 3, 4, -1, -2, -3, -127]);
    assert_eq!(l1.requant(1), (0x5000_0000, -1));
    assert_eq!(l1.bias(1), -10);
    assert_eq!(l1.weight_scale(1), 0.25);
    assert_eq!(l2.weights(), &[7, -7]);
    assert_eq!(l3.requant(0), (0, 0));
    assert_eq!(q.out_scale(), 0.4);
    assert_eq!(q.input_scale(1), 0.02);
    assert_eq!(q.duals_weight(), 0.0);
}

#[test]
fn v3_blobs_still_load_and_cannot_claim_the_duals_term() {
    let t = tiny();
    let mut v3 = tiny_payload_by_hand(&t);
    v3.truncate(v3.len() - 4); // v3 ends at the plant fingerprint
    let b = v3_blob(&v3);
    let (q, bound) = sapo_core::model::blob::parse_qnet_bound(&b).unwrap();
    assert_eq!(bound, 0x0123_4567_89AB_CDEF);
    assert_eq!((q.features(), q.duals_weight()), (Features::Paper, 0.0));
    let mut s = QScratch::new();
    assert_eq!(
        q.score_row(&[1.0, 0.0, 0.0, 0.0], &mut s).unwrap(),
        0.4f32 * 8595.0
    );
    // A v3 payload with the duals field appended has trailing bytes.
    let mut long = v3.clone();
    long.extend(0.0f32.to_le_bytes());
    assert_eq!(
        parse_qnet(&v3_blob(&long)).unwrap_err(),
        BlobError::TrailingBytes(4)
    );
    // v3 had no duals weight, so a v3 blob naming a duals variant is refused.
    let mut duals = v3.clone();
    duals[2] = Features::PaperDuals.code();
    assert_eq!(
        parse_qnet(&v3_blob(&duals)).unwrap_err(),
        BlobError::Value("features")
    );
}

#[test]
fn the_duals_weight_round_trips_and_is_checked() {
    let t = tiny();
    let mut wire = tiny_wire(&t);
    wire.features = Features::PaperDuals.code();
    wire.duals = 2.5;
    let mut buf = [0u8; 512];
    let len = encode_qnet(&wire, &mut buf).unwrap();
    let q = parse_qnet(&buf[..len]).unwrap();
    assert_eq!(
        (q.features(), q.duals_weight()),
        (Features::PaperDuals, 2.5)
    );
    for (features, w) in [
        (Features::PaperDuals.code(), f32::NAN),
        (Features::PaperDuals.code(), f32::INFINITY),
        (Features::Paper.code(), 1.0),
    ] {
        wire.features = features;
        wire.duals = w;
        let len = encode_qnet(&wire, &mut buf).unwrap();
        assert_eq!(
            parse_qnet(&buf[..len]).unwrap_err(),
            BlobError::Value("duals weight"),
            "features {features}, weight {w}"
        );
    }
    wire.features = 4;
    wire.duals = 0.0;
    let len = encode_qnet(&wire, &mut buf).unwrap();
    assert_eq!(
        parse_qnet(&buf[..len]).unwrap_err(),
        BlobError::Value("features")
    );
}

#[test]
fn tiny_blob_computes_by_hand() {
    // int16 activations, every zero point 0, the ReLU is the clamp to [0, 32767].
    // x = [u | psi] = [1, 0 | 0, 0], s_u = 0.01 -> q_u = [100, 0], q_psi = [0, 0].
    // h1[0] = MBQM(10 + 1*100, 2^30, 0) = 55
    // h1[1] = MBQM(-10 - 100, 0x5000_0000, -1): -110 * 0.625 -> -69, / 2 -> -35 -> clamp 0
    // h2 = MBQM(300 + 7*55 - 7*0, 2^30, -2): 685 * 0.5 -> 343, / 4 -> 86
    // head = -5 + 100 * 86 = 8595 -> A = 0.4 * 8595
    let t = tiny();
    let wire = tiny_wire(&t);
    let mut buf = [0u8; 512];
    let len = encode_qnet(&wire, &mut buf).unwrap();
    let q = parse_qnet(&buf[..len]).unwrap();
    let mut s = QScratch::new();
    let a = q.score_row(&[1.0, 0.0, 0.0, 0.0], &mut s).unwrap();
    assert_eq!(s.h1(2), &[55, 0]);
    assert_eq!(s.h2(1), &[86]);
    assert_eq!(s.head_acc(), 8595);
    assert_eq!(a, 0.4f32 * 8595.0);
    // Beyond the int8 range: u = 300 -> q_u = 30000 (an int8 input would have saturated).
    // h1[0] = MBQM(10 + 30000, 2^30, 0) = 15005, h1[1] = clamp(<0) = 0
    // h2 = MBQM(300 + 7*15005, 2^30, -2): 105335 * 0.5 -> 52668, / 4 -> 13167
    // head = -5 + 100 * 13167 = 1316695
    let a = q.score_row(&[300.0, 0.0, 0.0, 0.0], &mut s).unwrap();
    assert_eq!(s.h1(2), &[15005, 0]);
    assert_eq!(s.h2(1), &[13167]);
    assert_eq!(s.head_acc(), 1_316_695);
    assert_eq!(a, 0.4f32 * 1_316_695.0);
    // Saturation: u = 400 -> q_u = 40000 clamps to 32767 (never -32768 on the other side).
    // h1[0] = MBQM(10 + 32767, 2^30, 0) = 16388.5 -> 16389; h2: 300 + 7*16389 = 115023
    // -> 57511.5 -> 57512, / 4 -> 14378 -> head -5 + 1437800 = 1437795
    q.score_row(&[400.0, 0.0, 0.0, 0.0], &mut s).unwrap();
    assert_eq!(s.h1(2), &[16389, 0]);
    assert_eq!(s.h2(1), &[14378]);
    assert_eq!(s.head_acc(), 1_437_795);
    q.score_row(&[-400.0, 0.0, 0.0, 0.0], &mut s).unwrap();
    // h1[0] = clamp(MBQM(10 - 32767) < 0) = 0; h1[1] = MBQM(-10 + 32767, 0x5000_0000, -1):
    // 32757 * 0.625 = 20473.1 -> 20473, / 2 = 10236.5 -> 10237; h2 = MBQM(300 - 7*10237)
    // < 0 -> 0; head = -5.
    assert_eq!(s.h1(2), &[0, 10237]);
    assert_eq!(s.h2(1), &[0]);
    assert_eq!(s.head_acc(), -5);
}

#[test]
fn parsing_borrows_the_weights_in_place() {
    let fx = fixture(354, 18, 64, 64, Features::Paper, 1);
    let q = parse_qnet(&fx.blob).unwrap();
    let range = fx.blob.as_ptr_range();
    for l in q.layers() {
        let w = l.weights().as_ptr_range();
        assert!(range.start as usize <= w.start as usize && w.end as usize <= range.end as usize);
    }
    assert_eq!(q.layers()[0].weights().len(), 64 * 708);
    // The whole blob is the weights plus a little: ~46 KB at the default sizes.
    assert!(
        fx.blob.len() < 64 * 708 + 64 * 64 + 64 + 2048,
        "{}",
        fx.blob.len()
    );
}

#[test]
fn header_rejections_are_typed() {
    let fx = fixture(10, 4, 8, 8, Features::Paper, 2);
    let good = fx.blob.clone();
    assert!(parse_qnet(&good).is_ok());
    assert_eq!(
        parse_qnet(&good[..10]).unwrap_err(),
        BlobError::TooShort(10)
    );
    assert_eq!(parse_qnet(&[]).unwrap_err(), BlobError::TooShort(0));
    let mut b = good.clone();
    b[0] = b'X';
    assert_eq!(parse_qnet(&b).unwrap_err(), BlobError::BadMagic(*b"XAPQ"));
    let mut b = good.clone();
    b[4] = 5;
    assert_eq!(
        parse_qnet(&b).unwrap_err(),
        BlobError::UnsupportedVersion(5)
    );
    // Blobs of the old formats (v1: int8 activations; v2: no plant binding) are refused, not
    // misread or run unbound.
    assert_eq!(sapo_core::model::blob::QNET_VERSION, 4);
    for old in [1, 2] {
        let mut b = good.clone();
        b[4] = old;
        assert_eq!(
            parse_qnet(&b).unwrap_err(),
            BlobError::UnsupportedVersion(old as u16)
        );
    }
    let mut b = good.clone();
    b[7] = 1;
    assert_eq!(parse_qnet(&b).unwrap_err(), BlobError::Reserved(256));
    // Truncated and extended.
    let plen = (good.len() - HEADER_LEN) as u32;
    assert_eq!(
        parse_qnet(&good[..good.len() - 1]).unwrap_err(),
        BlobError::LengthMismatch(plen, plen as usize - 1)
    );
    let mut b = good.clone();
    b.push(0);
    assert_eq!(
        parse_qnet(&b).unwrap_err(),
        BlobError::LengthMismatch(plen, plen as usize + 1)
    );
    // A surrogate blob is not a weight blob.
    let mut sb = vec![0u8; surrogate_blob_len(2, 1)];
    encode_surrogate(2, 1, &[-1.0], &[1.0], &[1e-3, 2e-3], &mut sb).unwrap();
    assert_eq!(parse_qnet(&sb).unwrap_err(), BlobError::BadMagic(*b"SAPU"));
}

#[test]
fn every_payload_byte_flip_is_caught_by_the_crc() {
    let fx = fixture(6, 3, 4, 4, Features::PaperDelta, 3);
    let good = fx.blob.clone();
    let crc = u32::from_le_bytes(good[12..16].try_into().unwrap());
    for i in HEADER_LEN..good.len() {
        for bit in [0x01u8, 0x80] {
            let mut b = good.clone();
            b[i] ^= bit;
            match parse_qnet(&b) {
                Err(BlobError::BadCrc(h, _)) => assert_eq!(h, crc),
                other => panic!("byte {i} bit {bit:#x}: {other:?}"),
            }
        }
    }
}

/// Re-encodes a modified wire (the encoder does not validate, so a consistent-CRC but
/// semantically wrong blob can be built) and returns the parse error.
fn reject<'a>(t: &'a Tiny, f: impl FnOnce(&mut QNetWire<'a>)) -> BlobError {
    let mut w = tiny_wire(t);
    f(&mut w);
    let mut buf = [0u8; 1024];
    let len = encode_qnet(&w, &mut buf).unwrap();
    parse_qnet(&buf[..len]).unwrap_err()
}

#[test]
fn semantic_rejections_are_typed() {
    let bad8 = [1u8, 2, 3, 4, 0x80, 0, 0, 0];
    let nan = f32::NAN.to_le_bytes();
    let nanscale = [nan, 1.0f32.to_le_bytes()].concat();
    let badmult = [(1i32 << 29).to_le_bytes(), (1i32 << 30).to_le_bytes()].concat();
    let t = tiny();
    assert_eq!(reject(&t, |w| w.features = 7), BlobError::Value("features"));
    assert_eq!(reject(&t, |w| w.n = 0), BlobError::Shape("n = 0"));
    assert_eq!(reject(&t, |w| w.n = 513), BlobError::Capacity("n"));
    assert_eq!(reject(&t, |w| w.m = 19), BlobError::Capacity("m"));
    assert_eq!(
        reject(&t, |w| w.in_dim = 6),
        BlobError::Shape("in_dim != blocks * n")
    );
    assert_eq!(
        reject(&t, |w| w.features = 1),
        BlobError::Shape("in_dim != blocks * n")
    );
    assert_eq!(
        reject(&t, |w| w.lo[0] = 1.0),
        BlobError::Value("force bounds")
    );
    assert_eq!(
        reject(&t, |w| w.hi[0] = f32::INFINITY),
        BlobError::Value("force bounds")
    );
    assert_eq!(
        reject(&t, |w| w.m = 2),
        BlobError::Shape("bounds length != m")
    );
    assert_eq!(
        reject(&t, |w| w.input_scale[1] = 0.0),
        BlobError::Value("input scale")
    );
    assert_eq!(
        reject(&t, |w| {
            w.input_scale.pop();
        }),
        BlobError::Shape("input scales per block")
    );
    assert_eq!(
        reject(&t, |w| w.block_mult[1].1 = 31),
        BlobError::Value("requantisation multiplier")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.in_dim = 3),
        BlobError::Shape("layer input width does not chain")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.weights = Bytes(&bad8[..7])),
        BlobError::Shape("weights length != out * in")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.weights = Bytes(&bad8)),
        BlobError::Value("weight -128 (symmetric range is [-127, 127])")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.w_scale = Bytes(&nanscale)),
        BlobError::Value("weight scale")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.mult = Bytes(&badmult)),
        BlobError::Value("requantisation multiplier")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.shift = Bytes(&[0])),
        BlobError::Shape("per-channel requantisation length")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.bias = Bytes(&[0; 4])),
        BlobError::Shape("per-channel scale or bias length")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.s_out = -1.0),
        BlobError::Value("layer output scale")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.zp_in = 3),
        BlobError::Value("activation zero point (int16 activations are symmetric)")
    );
    assert_eq!(
        reject(&t, |w| {
            w.enc1.zp_out = -128;
            w.enc2.zp_in = -128
        }),
        BlobError::Value("activation zero point (int16 activations are symmetric)")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.s_in = 0.02),
        BlobError::Value("enc1 input quantisation")
    );
    assert_eq!(
        reject(&t, |w| w.enc2.s_in = 0.3),
        BlobError::Value("layer quantisation does not chain")
    );
    assert_eq!(
        reject(&t, |w| w.adv.zp_out = 1),
        BlobError::Shape("the head is not requantised")
    );
    assert_eq!(
        reject(&t, |w| w.out_scale = 0.0),
        BlobError::Value("out_scale")
    );
    assert_eq!(
        reject(&t, |w| w.enc1.out_dim = 129),
        BlobError::Capacity("hidden width")
    );
}

#[test]
fn undecodable_and_trailing_payloads_are_typed() {
    // A payload that ends inside a structure, with a valid header and CRC.
    let t = tiny();
    let w = tiny_wire(&t);
    let mut buf = [0u8; 512];
    let len = encode_qnet(&w, &mut buf).unwrap();
    let with_payload = |p: &[u8]| {
        let mut b = Vec::from(&buf[..HEADER_LEN]);
        b[8..12].copy_from_slice(&(p.len() as u32).to_le_bytes());
        b[12..16].copy_from_slice(&crc32(p).to_le_bytes());
        b.extend_from_slice(p);
        b
    };
    let short = with_payload(&buf[HEADER_LEN..len - 3]);
    assert_eq!(parse_qnet(&short).unwrap_err(), BlobError::Decode);
    let mut long = Vec::from(&buf[HEADER_LEN..len]);
    long.extend([1, 2, 3]);
    assert_eq!(
        parse_qnet(&with_payload(&long)).unwrap_err(),
        BlobError::TrailingBytes(3)
    );
    assert_eq!(
        parse_qnet(&with_payload(&[])).unwrap_err(),
        BlobError::Decode
    );
    // A byte-string length that runs past the end.
    let mut p = Vec::from(&buf[HEADER_LEN..len]);
    let idx = p.iter().position(|&b| b == 8).unwrap(); // enc1.weights length
    p[idx] = 0x7F;
    assert!(matches!(
        parse_qnet(&with_payload(&p)),
        Err(BlobError::Decode | BlobError::Shape(_))
    ));
    // The encoder reports a buffer that is too small.
    assert!(matches!(
        encode_qnet(&w, &mut buf[..20]),
        Err(BlobError::BufferTooSmall(_))
    ));
}

/// The surrogate blob borrows `U` in place, so it needs the host's aligned buffer
/// (`AlignedBlob`, feature `std`: on in every workspace build, which `host` and `sim` enable it
/// for).
#[cfg(feature = "std")]
#[test]
fn surrogate_round_trip_and_rejections() {
    use sapo_core::model::blob::AlignedBlob;
    let (n, m) = (5, 3);
    let u: Vec<f32> = (0..n * m).map(|i| 1e-3 * (i as f32 - 7.0)).collect();
    let lo = [-1000.0f32, -500.0, -200.0];
    let hi = [1000.0f32, 500.0, 800.0];
    let len = surrogate_blob_len(n, m);
    assert_eq!(len, 16 + 8 + 24 + 60);
    let mut store = AlignedBlob::zeroed(len);
    let bytes = store.as_bytes_mut();
    assert_eq!(encode_surrogate(n, m, &lo, &hi, &u, bytes).unwrap(), len);
    let blob = bytes[..len].to_vec();
    {
        let s = parse_surrogate(&bytes[..len]).unwrap();
        assert_eq!((s.n(), s.m()), (n, m));
        assert_eq!(s.u(), &u[..]);
        assert_eq!(s.lo(), &lo);
        assert_eq!(s.hi(), &hi);
        // Borrowed, not copied.
        assert_eq!(
            s.u().as_ptr() as usize,
            bytes.as_ptr() as usize + 16 + 8 + 24
        );
        let p = s.plant().unwrap();
        assert_eq!(p.column(2), &u[10..15]);
    }
    // Exact layout.
    assert_eq!(&blob[0..4], b"SAPU");
    assert_eq!(&blob[16..24], &[5, 0, 0, 0, 3, 0, 0, 0]);
    assert_eq!(&blob[24..28], &(-1000.0f32).to_le_bytes());
    assert_eq!(&blob[len - 4..len], &u[14].to_le_bytes());
    // Misaligned: the same bytes one byte further.
    let mut store2 = AlignedBlob::zeroed(len + 1);
    let b2 = store2.as_bytes_mut();
    b2[1..len + 1].copy_from_slice(&blob);
    assert_eq!(
        parse_surrogate(&b2[1..len + 1]).unwrap_err(),
        BlobError::Misaligned
    );
    // Non-finite U with a fresh CRC.
    let mut bad = u.clone();
    bad[4] = f32::NAN;
    let mut store3 = AlignedBlob::zeroed(len);
    let b3 = store3.as_bytes_mut();
    encode_surrogate(n, m, &lo, &hi, &bad, b3).unwrap();
    assert_eq!(
        parse_surrogate(&b3[..len]).unwrap_err(),
        BlobError::Value("U not finite")
    );
    encode_surrogate(n, m, &[1.0, -1.0, -1.0], &hi, &u, b3).unwrap();
    assert_eq!(
        parse_surrogate(&b3[..len]).unwrap_err(),
        BlobError::Value("force bounds")
    );
    // Wrong sizes at encode time and a corrupt byte at parse time.
    assert_eq!(
        encode_surrogate(n, m, &lo, &hi, &u[1..], b3).unwrap_err(),
        BlobError::Shape("surrogate slice lengths")
    );
    assert_eq!(
        encode_surrogate(513, 1, &[-1.0], &[1.0], &[0.0; 513], b3).unwrap_err(),
        BlobError::Capacity("surrogate size")
    );
    let mut store4 = AlignedBlob::zeroed(len);
    let b4 = store4.as_bytes_mut();
    b4[..len].copy_from_slice(&blob);
    b4[40] ^= 4;
    assert!(matches!(
        parse_surrogate(&b4[..len]),
        Err(BlobError::BadCrc(_, _))
    ));
}

#[test]
fn shapes_are_consistent_with_the_layer_helper() {
    // The helper used by the other tests builds the same structure as the by-hand one.
    let b: [Vec<u8>; 5] = [
        vec![1],
        1.0f32.to_le_bytes().to_vec(),
        vec![0; 4],
        vec![],
        vec![],
    ];
    let l = LayerWire {
        out_dim: 1,
        in_dim: 1,
        s_in: 1.0,
        zp_in: 0,
        s_out: 0.0,
        zp_out: 0,
        weights: Bytes(&b[0]),
        w_scale: Bytes(&b[1]),
        bias: Bytes(&b[2]),
        mult: Bytes(&b[3]),
        shift: Bytes(&b[4]),
    };
    let mut buf = [0u8; 64];
    let used = postcard::to_slice(&l, &mut buf).unwrap().len();
    assert_eq!(
        used,
        2 + 4 + 1 + 4 + 1 + (1 + 1) + (1 + 4) + (1 + 4) + 1 + 1
    );
}
