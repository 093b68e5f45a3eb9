//! Arbitrary bytes as a weight blob and as a surrogate blob. Nothing may panic; a blob that
//! parses must run a forward pass on any finite row without panicking.
#![no_main]

use libfuzzer_sys::fuzz_target;
use sapo_core::blob::{parse_qnet, parse_surrogate, HEADER_LEN};
use sapo_core::crc::crc32;
use sapo_core::qnet::QScratch;

fuzz_target!(|data: &[u8]| {
    let _ = parse_qnet(data);
    // Fix up the header so that the fuzzer reaches the payload decoder, not only the CRC.
    if data.len() >= HEADER_LEN {
        let mut b = data.to_vec();
        b[..4].copy_from_slice(b"SAPQ");
        b[4..8].copy_from_slice(&[1, 0, 0, 0]);
        let len = (b.len() - HEADER_LEN) as u32;
        b[8..12].copy_from_slice(&len.to_le_bytes());
        let crc = crc32(&b[HEADER_LEN..]);
        b[12..16].copy_from_slice(&crc.to_le_bytes());
        if let Ok(q) = parse_qnet(&b) {
            let row = vec![0.25f32; q.in_dim()];
            let mut s = Box::new(QScratch::new());
            let _ = q.score_row(&row, &mut s);
            let _ = q.forward_dequantised(&row, None, None);
        }
        // The same bytes as a surrogate blob (aligned copy).
        b[..4].copy_from_slice(b"SAPU");
        let words: Vec<u32> = b
            .chunks(4)
            .map(|c| c.iter().rev().fold(0u32, |a, &x| (a << 8) | x as u32))
            .collect();
        // SAFETY: u8 has no alignment or validity requirements; the length is within the Vec.
        let bytes = unsafe { std::slice::from_raw_parts(words.as_ptr() as *const u8, b.len()) };
        if let Ok(s) = parse_surrogate(bytes) {
            let _ = s.plant();
        }
    }
});
