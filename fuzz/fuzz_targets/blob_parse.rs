//! Arbitrary bytes as a weight blob and as a surrogate blob, in the formats of this build
//! ([`QNET_VERSION`], [`SURROGATE_VERSION`]). Nothing may panic; a weight blob that parses must
//! run a forward pass on any finite row, and a surrogate blob that parses must give a plant (or
//! a typed error) and a fingerprint.
//!
//! The raw input goes through both parsers as it is (header checks). Then its bytes after the
//! header become the payload of a blob with a correct header (magic, current version, length,
//! CRC), so that the fuzzer reaches the payload decoders: seeded with the real blobs
//! (`fuzz/seeds/blob_parse/`, written by `fuzz/make-seeds.sh`), its mutations are mutations of
//! real payloads.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sapo_core::crc::crc32;
use sapo_core::model::blob::{
    parse_qnet, parse_qnet_bound, parse_surrogate, plant_fingerprint, AlignedBlob, HEADER_LEN,
    QNET_MAGIC, QNET_VERSION, SURROGATE_MAGIC, SURROGATE_VERSION,
};
use sapo_core::net::qnet::QScratch;

/// `payload` behind a valid header, in a 4-byte aligned buffer (the surrogate view borrows
/// `U` as `&[f32]` in place).
fn with_header(magic: [u8; 4], version: u16, payload: &[u8]) -> AlignedBlob {
    let mut b = Vec::with_capacity(HEADER_LEN + payload.len());
    b.extend_from_slice(&magic);
    b.extend_from_slice(&version.to_le_bytes());
    b.extend_from_slice(&[0, 0]);
    b.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    b.extend_from_slice(&crc32(payload).to_le_bytes());
    b.extend_from_slice(payload);
    AlignedBlob::from_bytes(&b)
}

fn weights(b: &[u8]) {
    let _ = parse_qnet_bound(b);
    if let Ok(q) = parse_qnet(b) {
        let row = vec![0.25f32; q.in_dim()];
        let mut s = Box::new(QScratch::new());
        let _ = q.score_row(&row, &mut s);
        let _ = q.forward_dequantised(&row, None, None);
    }
}

fn surrogate(b: &[u8]) {
    let _ = plant_fingerprint(b);
    if let Ok(s) = parse_surrogate(b) {
        if let Ok(p) = s.plant() {
            let _ = (p.n(), p.m());
        }
    }
}

fuzz_target!(|data: &[u8]| {
    // The input as it is, aligned.
    let store = AlignedBlob::from_bytes(data);
    let aligned = store.as_bytes();
    weights(aligned);
    surrogate(aligned);
    // Its payload behind correct headers of both kinds.
    let payload = data.get(HEADER_LEN..).unwrap_or(&[]);
    let q = with_header(QNET_MAGIC, QNET_VERSION, payload);
    weights(q.as_bytes());
    let s = with_header(SURROGATE_MAGIC, SURROGATE_VERSION, payload);
    surrogate(s.as_bytes());
});
