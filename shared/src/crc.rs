//! CRC-32 (IEEE 802.3, the zlib / PNG / Ethernet polynomial), used by the weight blob, the
//! surrogate blob and the link frames, and CRC-64/XZ, the plant fingerprint
//! ([`crate::model::blob::plant_fingerprint`]).
//!
//! Both come from the `crc` crate's catalogue (no_std, tables built at compile time, so they
//! live in flash and cost nothing at start-up): [`crc::CRC_32_ISO_HDLC`] (width 32, reflected
//! polynomial `0xEDB88320`, initial value and final XOR `0xFFFFFFFF`; check value
//! `crc32(b"123456789") == 0xCBF43926`) and [`crc::CRC_64_XZ`] (check value
//! `0x995DC9BBDF1939FA`). One byte per table step: about 8 instructions per byte on a
//! Cortex-M4, i.e. ~30 us for a 2 KB frame at 168 MHz, small next to an episode. This module
//! keeps the names the rest of the core uses; the tests below pin the catalogue values and a
//! bit-at-a-time reference.
//!
//! ```
//! use sapo_core::crc::{crc32, crc64, Crc32};
//! assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
//! assert_eq!(crc64(b"123456789"), 0x995D_C9BB_DF19_39FA);
//! // Incremental use gives the same value.
//! let mut c = Crc32::new();
//! c.update(b"1234");
//! c.update(b"56789");
//! assert_eq!(c.finish(), 0xCBF4_3926);
//! ```

/// CRC-32/ISO-HDLC (the IEEE polynomial) from the catalogue.
static CRC32: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
/// CRC-64/XZ from the catalogue, bit by bit (no 2 KB table in flash: the controller computes
/// one fingerprint at boot, ~8 ms for a 26 KB surrogate at 168 MHz).
static CRC64: crc::Crc<u64, crc::NoTable> = crc::Crc::<u64, crc::NoTable>::new(&crc::CRC_64_XZ);

/// An incremental CRC-32 (IEEE) computation.
#[derive(Clone)]
pub struct Crc32 {
    digest: crc::Digest<'static, u32>,
}

impl core::fmt::Debug for Crc32 {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Crc32")
    }
}

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh computation.
    #[inline]
    pub const fn new() -> Self {
        Crc32 {
            digest: CRC32.digest(),
        }
    }

    /// Feeds `bytes`.
    #[inline]
    pub fn update(&mut self, bytes: &[u8]) {
        self.digest.update(bytes);
    }

    /// The CRC of everything fed so far.
    #[inline]
    pub fn finish(&self) -> u32 {
        self.digest.clone().finalize()
    }
}

/// CRC-32 (IEEE) of `bytes`.
#[inline]
pub fn crc32(bytes: &[u8]) -> u32 {
    CRC32.checksum(bytes)
}

/// CRC-64/XZ of `bytes`.
#[inline]
pub fn crc64(bytes: &[u8]) -> u64 {
    CRC64.checksum(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The reflected IEEE polynomial.
    const POLY: u32 = 0xEDB8_8320;

    /// Bit-at-a-time reference straight from the definition.
    fn crc32_bitwise(bytes: &[u8]) -> u32 {
        let mut c = 0xFFFF_FFFFu32;
        for &b in bytes {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 { POLY ^ (c >> 1) } else { c >> 1 };
            }
        }
        !c
    }

    #[test]
    fn catalogue_check_values() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        // zlib.crc32(b"The quick brown fox jumps over the lazy dog")
        assert_eq!(
            crc32(b"The quick brown fox jumps over the lazy dog"),
            0x414F_A339
        );
        assert_eq!(crc64(b"123456789"), 0x995D_C9BB_DF19_39FA);
        assert_eq!(crc64(b""), 0);
    }

    #[test]
    fn table_matches_bitwise_on_all_lengths() {
        let data: [u8; 300] =
            core::array::from_fn(|i| (i as u32).wrapping_mul(2_654_435_761).to_le_bytes()[3]);
        for len in 0..data.len() {
            assert_eq!(
                crc32(&data[..len]),
                crc32_bitwise(&data[..len]),
                "len {len}"
            );
        }
    }
}
