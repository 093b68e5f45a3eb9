//! The two artefacts the host bakes into the controller image, as wire formats: the quantised
//! (int8 weights, int16 activations) weight blob (`weights.bin`, magic `SAPQ`) and the surrogate blob (`surrogate.bin`, magic
//! `SAPU`). Both are parsed **in place**: the parsed views borrow the weights and `U` from the
//! byte slice (flash on the controller), nothing is copied.
//!
//! # Common header (16 bytes, little-endian)
//!
//! | offset | size | field        | value                                             |
//! |-------:|-----:|--------------|---------------------------------------------------|
//! | 0      | 4    | magic        | `b"SAPQ"` (weights) or `b"SAPU"` (surrogate)       |
//! | 4      | 2    | version      | `u16`, currently [`QNET_VERSION`] / [`SURROGATE_VERSION`] |
//! | 6      | 2    | reserved     | `0` (rejected otherwise, so it can become flags)  |
//! | 8      | 4    | payload_len  | `u32`, bytes after the header; the blob is exactly `16 + payload_len` |
//! | 12     | 4    | payload_crc  | `u32`, CRC-32/IEEE ([`crate::crc`]) of the payload |
//!
//! Checks run in this order and the first failure is reported: length >= 16, magic, version,
//! reserved, `payload_len` against the actual length, CRC, payload decode, payload semantics.
//!
//! # Weight payload (`SAPQ` v4): postcard
//!
//! Version history: v1 had int8 activations (inputs symmetric int8, hidden activations
//! asymmetric int8 with zero point `-128`); v2 has int16 activations (inputs and hidden
//! activations symmetric int16, every activation zero point 0); v3 is v2 with one more field
//! at the end, `plant`: the fingerprint of the surrogate the weights were exported for; v4
//! (this build) is v3 with one more field at the end, `duals`, the weight of the LP-duals term
//! of the advantage (feature codes 2 and 3, see [`Features`]). The scales and multipliers of a
//! v1 blob mean something else, and a v2 blob says nothing about its plant, so both are
//! rejected with [`BlobError::UnsupportedVersion`]; a controller must not guess which plant a
//! network belongs to. Re-export them (`sapo export`). A v3 blob is still read (as `duals =
//! 0`; a v3 blob with feature code 2 or 3 is refused, as no v3 exporter wrote one).
//!
//! # The plant fingerprint
//!
//! [`plant_fingerprint`]: CRC-64/XZ ([`crate::crc::crc64`]) of a surrogate blob's payload (n,
//! m, the force bounds and `U` as f32, i.e. everything the controller knows of its plant).
//! The exporter writes the fingerprint of the surrogate it exports for into the weights
//! (`plant`); the controller recomputes it from the surrogate in its flash and refuses
//! weights bound to another one ([`crate::controller::ControllerError::PlantMismatch`]).
//!
//! The payload is one [`QNetWire`] in postcard's wire format (postcard 1.x spec: unsigned
//! integers `> u8` as LEB128 varints, signed ones zigzag + varint, `u8`/`i8` as one byte, `f32`
//! as 4 little-endian bytes, a sequence or byte string as a varint length then its items, a
//! struct as its fields in order with no tags). The payload must be consumed exactly.
//!
//! | field          | type                 | meaning                                          |
//! |----------------|----------------------|--------------------------------------------------|
//! | `n`            | `u16`                | gap components per block, `1..=N_MAX`            |
//! | `m`            | `u8`                 | candidate actuators, `1..=M_MAX`                 |
//! | `features`     | `u8`                 | 0 = `paper` (`[u, psi]`), 1 = `paper+delta`, 2 = `paper+duals`, 3 = `paper+delta+duals` |
//! | `in_dim`       | `u16`                | `blocks * n`                                     |
//! | `lo`, `hi`     | `[f32]` (len `m`)    | force bounds per actuator (lbf), `lo <= 0 <= hi`, `lo < hi` |
//! | `input_scale`  | `[f32]` (len blocks) | symmetric int16 input scale per block, `> 0`     |
//! | `block_mult`   | `[(i32, i8)]` (len blocks) | Q31 multiplier and shift of `s_b / s_0`; entry 0 is `(1<<30, 1)` |
//! | `enc1`, `enc2`, `adv` | [`LayerWire`] | the three layers                                 |
//! | `out_scale`    | `f32`                | advantage per unit of the head accumulator, `> 0` |
//! | `plant`        | `u64` (varint)       | [`plant_fingerprint`] of the surrogate exported for |
//! | `duals`        | `f32`                | weight of the LP-duals term (finite; 0 unless code 2 or 3) |
//!
//! A [`LayerWire`] is `out_dim: u16, in_dim: u16, s_in: f32, zp_in: i8, s_out: f32, zp_out: i8`,
//! then five byte strings: `weights` (`out_dim * in_dim` int8, row-major `out x in`, in
//! `[-127, 127]`), `w_scale` (`f32` LE per channel, `> 0`), `bias` (`i32` LE per channel, at
//! the accumulator scale `s_in w_scale[c]`), `mult` (`i32` LE per channel, in `[2^30, 2^31)`
//! or 0) and `shift` (`i8` per channel, in `[-31, 30]`). `s_out` is the scale of the layer's
//! int16 output (`h = s_out q`, `q` in `[0, 32767]`). The zero points must be 0 in v2 (the
//! fields are kept so that an asymmetric variant needs no layout change). The head (`adv`) has
//! `out_dim = 1`, empty `mult` and `shift`, and `s_out = 0`, `zp_out = 0` (it is not
//! requantised). Shapes chain: `enc1.in_dim = in_dim`, `enc2.in_dim = enc1.out_dim`,
//! `adv.in_dim = enc2.out_dim`; hidden widths are `<= H_MAX`; `enc1.s_in = input_scale[0]`,
//! and each later layer's `s_in` equals the previous layer's `s_out`.
//!
//! The byte strings are borrowed: int8 weights need no alignment, and the per-channel `i32`/`f32`
//! values are read with `from_le_bytes` (a handful per output channel, off the hot loop).
//!
//! # Surrogate payload (`SAPU` v1): raw little-endian, 4-byte aligned
//!
//! `n: u32`, `m: u32`, `lo: [f32; m]`, `hi: [f32; m]`, `U: [f32; n * m]` column-major
//! (`U[j * n + i]`). No varints, so that `U` sits at a fixed offset (`16 + 8 + 8 m`, a multiple
//! of 4) and can be borrowed as `&[f32]` when the blob itself is 4-byte aligned (the firmware
//! includes it with an aligned wrapper; a misaligned blob is rejected, never copied). Every
//! value must be finite; the bounds as for the weights.
//!
//! On the host, [`AlignedBlob`] (feature `std`) is that buffer:
//!
//! ```
//! # #[cfg(feature = "std")] {
//! use sapo_core::model::blob::{encode_surrogate, parse_surrogate, surrogate_blob_len, AlignedBlob};
//! let u = [1.0e-3f32, 2.0e-3, 3.0e-3, 4.0e-3, 5.0e-3, 6.0e-3];
//! let len = surrogate_blob_len(3, 2);
//! let mut blob = AlignedBlob::zeroed(len);
//! let written = encode_surrogate(3, 2, &[-1000.0; 2], &[1000.0; 2], &u, blob.as_bytes_mut()).unwrap();
//! assert_eq!(written, len);
//! let s = parse_surrogate(blob.as_bytes()).unwrap();
//! assert_eq!(s.u(), &u);
//! # }
//! ```

use crate::crc::crc32;
use crate::net::qnet::{Features, QLayer, QNet, BLOCKS_MAX, H_MAX};
use crate::plant::{Plant, PlantError};
use crate::{M_MAX, N_MAX};
use core::fmt;
use serde::{Deserialize, Serialize};

/// Magic of the weight blob.
pub const QNET_MAGIC: [u8; 4] = *b"SAPQ";
/// Magic of the surrogate blob.
pub const SURROGATE_MAGIC: [u8; 4] = *b"SAPU";
/// Current weight-blob format version (4: v3 and the LP-duals weight; 3 is still read, 1 and 2
/// are rejected).
pub const QNET_VERSION: u16 = 4;
/// The oldest weight-blob version this build reads (v3: no LP-duals term).
pub const QNET_VERSION_V3: u16 = 3;

fn features_code_has_duals(code: u8) -> bool {
    Features::from_code(code).is_some_and(Features::duals)
}
/// Current surrogate-blob format version.
pub const SURROGATE_VERSION: u16 = 1;
/// Size of the common header.
pub const HEADER_LEN: usize = 16;

/// Why a blob was rejected (or could not be written).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum BlobError {
    /// Fewer bytes than the header (or the fixed part of the payload).
    TooShort(usize),
    /// The magic is not the expected one.
    BadMagic([u8; 4]),
    /// A format version this build does not read.
    UnsupportedVersion(u16),
    /// The reserved header field is not zero.
    Reserved(u16),
    /// `payload_len` in the header disagrees with the bytes present (header, actual).
    LengthMismatch(u32, usize),
    /// The payload CRC does not match (header, computed).
    BadCrc(u32, u32),
    /// The payload is not a valid postcard encoding of the expected structure.
    Decode,
    /// Bytes left over after the payload structure.
    TrailingBytes(usize),
    /// A size is beyond the compile-time capacity (`N_MAX`, `M_MAX`, `H_MAX`).
    Capacity(&'static str),
    /// Dimensions that do not chain or match (`what`).
    Shape(&'static str),
    /// A value out of its allowed range (`what`).
    Value(&'static str),
    /// The surrogate blob is not 4-byte aligned, so `U` cannot be borrowed as `f32`.
    Misaligned,
    /// The output buffer is too small to encode into (needed).
    BufferTooSmall(usize),
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BlobError::TooShort(n) => write!(f, "blob: only {n} bytes"),
            BlobError::BadMagic(m) => write!(f, "blob: bad magic {m:02x?}"),
            BlobError::UnsupportedVersion(v) => write!(f, "blob: unsupported format version {v}"),
            BlobError::Reserved(v) => write!(f, "blob: reserved header field is {v}, expected 0"),
            BlobError::LengthMismatch(h, a) => {
                write!(f, "blob: header says {h} payload bytes, {a} present")
            }
            BlobError::BadCrc(h, c) => {
                write!(
                    f,
                    "blob: payload CRC {c:#010x} does not match header {h:#010x}"
                )
            }
            BlobError::Decode => write!(f, "blob: payload does not decode"),
            BlobError::TrailingBytes(n) => write!(f, "blob: {n} bytes after the payload structure"),
            BlobError::Capacity(w) => write!(f, "blob: {w} exceeds this build's capacity"),
            BlobError::Shape(w) => write!(f, "blob: inconsistent shape: {w}"),
            BlobError::Value(w) => write!(f, "blob: value out of range: {w}"),
            BlobError::Misaligned => write!(f, "blob: surrogate blob is not 4-byte aligned"),
            BlobError::BufferTooSmall(n) => {
                write!(f, "blob: output buffer too small ({n} bytes needed)")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for BlobError {}

/// A borrowed byte string, encoded with postcard's byte-string form (varint length + bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Bytes<'a>(pub &'a [u8]);

impl Serialize for Bytes<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(self.0)
    }
}

impl<'de: 'a, 'a> Deserialize<'de> for Bytes<'a> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        <&'a [u8]>::deserialize(d).map(Bytes)
    }
}

/// One layer as stored (see the module docs for the constraints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerWire<'a> {
    /// Output channels.
    pub out_dim: u16,
    /// Inputs per channel.
    pub in_dim: u16,
    /// Input scale.
    pub s_in: f32,
    /// Input zero point (0: symmetric int16 activations).
    pub zp_in: i8,
    /// Output scale (0 for the head).
    pub s_out: f32,
    /// Output zero point (0).
    pub zp_out: i8,
    /// int8 weights, row-major `out x in`.
    #[serde(borrow)]
    pub weights: Bytes<'a>,
    /// f32 LE weight scale per channel.
    #[serde(borrow)]
    pub w_scale: Bytes<'a>,
    /// i32 LE bias per channel (accumulator scale).
    #[serde(borrow)]
    pub bias: Bytes<'a>,
    /// i32 LE Q31 multiplier per channel (empty for the head).
    #[serde(borrow)]
    pub mult: Bytes<'a>,
    /// i8 shift per channel (empty for the head).
    #[serde(borrow)]
    pub shift: Bytes<'a>,
}

/// The weight payload (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QNetWire<'a> {
    /// Gap components per block.
    pub n: u16,
    /// Candidate actuators.
    pub m: u8,
    /// [`Features::code`]: 0 = `paper`, 1 = `paper+delta`, 2 = `paper+duals`, 3 =
    /// `paper+delta+duals`.
    pub features: u8,
    /// Row length.
    pub in_dim: u16,
    /// Lower force bounds (lbf).
    pub lo: heapless::Vec<f32, M_MAX>,
    /// Upper force bounds (lbf).
    pub hi: heapless::Vec<f32, M_MAX>,
    /// Symmetric input scale per block.
    pub input_scale: heapless::Vec<f32, BLOCKS_MAX>,
    /// `(q, shift)` of `s_b / s_0` per block.
    pub block_mult: heapless::Vec<(i32, i8), BLOCKS_MAX>,
    /// Layer 1.
    #[serde(borrow)]
    pub enc1: LayerWire<'a>,
    /// Layer 2.
    #[serde(borrow)]
    pub enc2: LayerWire<'a>,
    /// The advantage head.
    #[serde(borrow)]
    pub adv: LayerWire<'a>,
    /// Advantage per unit of the head accumulator.
    pub out_scale: f32,
    /// [`plant_fingerprint`] of the surrogate the weights were exported for.
    pub plant: u64,
    /// Weight of the LP-duals term of the advantage (v4; 0 unless the features have it).
    pub duals: f32,
}

/// The v3 payload: [`QNetWire`] without `duals` (read for old blobs, never written).
#[derive(Clone, Debug, PartialEq, Deserialize)]
struct QNetWireV3<'a> {
    n: u16,
    m: u8,
    features: u8,
    in_dim: u16,
    lo: heapless::Vec<f32, M_MAX>,
    hi: heapless::Vec<f32, M_MAX>,
    input_scale: heapless::Vec<f32, BLOCKS_MAX>,
    block_mult: heapless::Vec<(i32, i8), BLOCKS_MAX>,
    #[serde(borrow)]
    enc1: LayerWire<'a>,
    #[serde(borrow)]
    enc2: LayerWire<'a>,
    #[serde(borrow)]
    adv: LayerWire<'a>,
    out_scale: f32,
    plant: u64,
}

impl<'a> From<QNetWireV3<'a>> for QNetWire<'a> {
    fn from(w: QNetWireV3<'a>) -> Self {
        QNetWire {
            n: w.n,
            m: w.m,
            features: w.features,
            in_dim: w.in_dim,
            lo: w.lo,
            hi: w.hi,
            input_scale: w.input_scale,
            block_mult: w.block_mult,
            enc1: w.enc1,
            enc2: w.enc2,
            adv: w.adv,
            out_scale: w.out_scale,
            plant: w.plant,
            duals: 0.0,
        }
    }
}

/// Checks the common header and the CRC; returns the payload.
fn read_header(bytes: &[u8], magic: [u8; 4], version: u16) -> Result<&[u8], BlobError> {
    read_header_any(bytes, magic, version..=version).map(|(p, _)| p)
}

/// [`read_header`] for any version in `versions`; also returns the version read.
fn read_header_any(
    bytes: &[u8],
    magic: [u8; 4],
    versions: core::ops::RangeInclusive<u16>,
) -> Result<(&[u8], u16), BlobError> {
    if bytes.len() < HEADER_LEN {
        return Err(BlobError::TooShort(bytes.len()));
    }
    let m = [bytes[0], bytes[1], bytes[2], bytes[3]];
    if m != magic {
        return Err(BlobError::BadMagic(m));
    }
    let v = u16::from_le_bytes([bytes[4], bytes[5]]);
    if !versions.contains(&v) {
        return Err(BlobError::UnsupportedVersion(v));
    }
    let r = u16::from_le_bytes([bytes[6], bytes[7]]);
    if r != 0 {
        return Err(BlobError::Reserved(r));
    }
    let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    let crc = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]);
    let payload = &bytes[HEADER_LEN..];
    if len as usize != payload.len() {
        return Err(BlobError::LengthMismatch(len, payload.len()));
    }
    let got = crc32(payload);
    if got != crc {
        return Err(BlobError::BadCrc(crc, got));
    }
    Ok((payload, v))
}

fn write_header(out: &mut [u8], magic: [u8; 4], version: u16, payload_len: usize) {
    let crc = crc32(&out[HEADER_LEN..HEADER_LEN + payload_len]);
    out[0..4].copy_from_slice(&magic);
    out[4..6].copy_from_slice(&version.to_le_bytes());
    out[6..8].copy_from_slice(&0u16.to_le_bytes());
    out[8..12].copy_from_slice(&(payload_len as u32).to_le_bytes());
    out[12..16].copy_from_slice(&crc.to_le_bytes());
}

/// Writes a weight blob for `wire` into `out`; returns its length.
pub fn encode_qnet(wire: &QNetWire<'_>, out: &mut [u8]) -> Result<usize, BlobError> {
    if out.len() < HEADER_LEN {
        return Err(BlobError::BufferTooSmall(HEADER_LEN));
    }
    let cap = out.len();
    let used = postcard::to_slice(wire, &mut out[HEADER_LEN..])
        .map_err(|_| BlobError::BufferTooSmall(cap + 1))?
        .len();
    write_header(out, QNET_MAGIC, QNET_VERSION, used);
    Ok(HEADER_LEN + used)
}

/// Parses and validates a weight blob, borrowing the weights from `bytes`.
pub fn parse_qnet(bytes: &[u8]) -> Result<QNet<'_>, BlobError> {
    parse_qnet_bound(bytes).map(|(q, _)| q)
}

/// Parses and validates a weight blob; also returns the [`plant_fingerprint`] it records.
pub fn parse_qnet_bound(bytes: &[u8]) -> Result<(QNet<'_>, u64), BlobError> {
    let (payload, version) = read_header_any(bytes, QNET_MAGIC, QNET_VERSION_V3..=QNET_VERSION)?;
    let (w, rest): (QNetWire<'_>, &[u8]) = if version == QNET_VERSION_V3 {
        let (w, rest): (QNetWireV3<'_>, &[u8]) =
            postcard::take_from_bytes(payload).map_err(|_| BlobError::Decode)?;
        (w.into(), rest)
    } else {
        postcard::take_from_bytes(payload).map_err(|_| BlobError::Decode)?
    };
    if version == QNET_VERSION_V3 && features_code_has_duals(w.features) {
        // v3 had no duals weight: such a code cannot come from a v3 exporter.
        return Err(BlobError::Value("features"));
    }
    if !rest.is_empty() {
        return Err(BlobError::TrailingBytes(rest.len()));
    }
    Ok((qnet_from_wire(&w)?, w.plant))
}

/// The plant fingerprint of a surrogate blob: CRC-64/XZ of its payload (after the header and
/// CRC checks of [`parse_surrogate`]; the payload itself is not decoded here).
pub fn plant_fingerprint(surrogate: &[u8]) -> Result<u64, BlobError> {
    read_header(surrogate, SURROGATE_MAGIC, SURROGATE_VERSION).map(crate::crc::crc64)
}

/// A fingerprint of a whole weight blob (CRC-64/XZ of its bytes, header included), to name
/// the weights in a controller's `info`; 0 for no weights.
pub fn weights_fingerprint(weights: &[u8]) -> u64 {
    if weights.is_empty() {
        0
    } else {
        crate::crc::crc64(weights)
    }
}

fn qnet_from_wire<'a>(w: &QNetWire<'a>) -> Result<QNet<'a>, BlobError> {
    let features = Features::from_code(w.features).ok_or(BlobError::Value("features"))?;
    let n = w.n as usize;
    let m = w.m as usize;
    if n == 0 {
        return Err(BlobError::Shape("n = 0"));
    }
    if n > N_MAX {
        return Err(BlobError::Capacity("n"));
    }
    if m == 0 {
        return Err(BlobError::Shape("m = 0"));
    }
    if m > M_MAX {
        return Err(BlobError::Capacity("m"));
    }
    let blocks = features.blocks();
    if w.in_dim as usize != blocks * n {
        return Err(BlobError::Shape("in_dim != blocks * n"));
    }
    if w.lo.len() != m || w.hi.len() != m {
        return Err(BlobError::Shape("bounds length != m"));
    }
    let (lo, hi) = bounds(&w.lo, &w.hi)?;
    if w.input_scale.len() != blocks || w.block_mult.len() != blocks {
        return Err(BlobError::Shape("input scales per block"));
    }
    let mut in_scale = [1f32; BLOCKS_MAX];
    let mut in_inv = [1f32; BLOCKS_MAX];
    let mut block_mult = [(1i32 << 30, 1i32); BLOCKS_MAX];
    for b in 0..blocks {
        let s = w.input_scale[b];
        if !(s.is_finite() && s > 0.0 && (1.0 / s).is_finite()) {
            return Err(BlobError::Value("input scale"));
        }
        in_scale[b] = s;
        in_inv[b] = 1.0 / s;
        let (q, sh) = w.block_mult[b];
        check_multiplier(q, sh as i32)?;
        block_mult[b] = (q, sh as i32);
    }
    let l1 = layer(&w.enc1, w.in_dim as usize, true)?;
    let l2 = layer(&w.enc2, l1.out_dim, true)?;
    let head = layer(&w.adv, l2.out_dim, false)?;
    if head.out_dim != 1 {
        return Err(BlobError::Shape("adv.out_dim != 1"));
    }
    if l1.zp_in != 0 || l1.s_in != in_scale[0] {
        return Err(BlobError::Value("enc1 input quantisation"));
    }
    if l2.s_in != l1.s_out
        || l2.zp_in != l1.zp_out
        || head.s_in != l2.s_out
        || head.zp_in != l2.zp_out
    {
        return Err(BlobError::Value("layer quantisation does not chain"));
    }
    if !(w.out_scale.is_finite() && w.out_scale > 0.0) {
        return Err(BlobError::Value("out_scale"));
    }
    if !w.duals.is_finite() || (!features.duals() && w.duals != 0.0) {
        return Err(BlobError::Value("duals weight"));
    }
    Ok(QNet {
        n,
        m,
        features,
        lo,
        hi,
        in_scale,
        in_inv,
        block_mult,
        l1,
        l2,
        head,
        out_scale: w.out_scale,
        duals: w.duals,
    })
}

fn bounds(lo: &[f32], hi: &[f32]) -> Result<([f32; M_MAX], [f32; M_MAX]), BlobError> {
    let mut l = [0f32; M_MAX];
    let mut h = [0f32; M_MAX];
    for (j, (&a, &b)) in lo.iter().zip(hi).enumerate().take(M_MAX) {
        if !(a.is_finite() && b.is_finite() && a < b && a <= 0.0 && b >= 0.0) {
            return Err(BlobError::Value("force bounds"));
        }
        l[j] = a;
        h[j] = b;
    }
    Ok((l, h))
}

fn check_multiplier(q: i32, shift: i32) -> Result<(), BlobError> {
    if !(q == 0 || q >= 1 << 30) || !(-31..=30).contains(&shift) {
        return Err(BlobError::Value("requantisation multiplier"));
    }
    Ok(())
}

fn layer<'a>(w: &LayerWire<'a>, in_dim: usize, hidden: bool) -> Result<QLayer<'a>, BlobError> {
    let out = w.out_dim as usize;
    if w.in_dim as usize != in_dim {
        return Err(BlobError::Shape("layer input width does not chain"));
    }
    if out == 0 {
        return Err(BlobError::Shape("layer with no outputs"));
    }
    if out > H_MAX {
        return Err(BlobError::Capacity("hidden width"));
    }
    if w.weights.0.len() != out * in_dim {
        return Err(BlobError::Shape("weights length != out * in"));
    }
    if w.w_scale.0.len() != 4 * out || w.bias.0.len() != 4 * out {
        return Err(BlobError::Shape("per-channel scale or bias length"));
    }
    let weights = as_i8(w.weights.0);
    if weights.contains(&i8::MIN) {
        return Err(BlobError::Value(
            "weight -128 (symmetric range is [-127, 127])",
        ));
    }
    for c in w.w_scale.0.chunks_exact(4) {
        let s = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        if !(s.is_finite() && s > 0.0) {
            return Err(BlobError::Value("weight scale"));
        }
    }
    if !(w.s_in.is_finite() && w.s_in > 0.0) {
        return Err(BlobError::Value("layer input scale"));
    }
    if hidden {
        if w.mult.0.len() != 4 * out || w.shift.0.len() != out {
            return Err(BlobError::Shape("per-channel requantisation length"));
        }
        for (q, &s) in w.mult.0.chunks_exact(4).zip(w.shift.0) {
            check_multiplier(i32::from_le_bytes([q[0], q[1], q[2], q[3]]), s as i8 as i32)?;
        }
        if !(w.s_out.is_finite() && w.s_out > 0.0) {
            return Err(BlobError::Value("layer output scale"));
        }
    } else if !w.mult.0.is_empty() || !w.shift.0.is_empty() || w.s_out != 0.0 || w.zp_out != 0 {
        return Err(BlobError::Shape("the head is not requantised"));
    }
    if w.zp_in != 0 || w.zp_out != 0 {
        return Err(BlobError::Value(
            "activation zero point (int16 activations are symmetric)",
        ));
    }
    Ok(QLayer {
        out_dim: out,
        in_dim,
        w: weights,
        w_scale: w.w_scale.0,
        bias: w.bias.0,
        mult: w.mult.0,
        shift: w.shift.0,
        s_in: w.s_in,
        s_out: w.s_out,
        zp_in: w.zp_in as i32,
        zp_out: w.zp_out as i32,
    })
}

/// Reinterprets bytes as int8 (same size and alignment, every bit pattern valid).
fn as_i8(b: &[u8]) -> &[i8] {
    // SAFETY: `u8` and `i8` have identical size and alignment and no invalid values; the
    // lifetime and length are carried over unchanged.
    unsafe { core::slice::from_raw_parts(b.as_ptr() as *const i8, b.len()) }
}

// ------------------------------------------------------------------------------------------

/// The surrogate as stored in a `SAPU` blob: `U` borrowed as `f32`, bounds copied.
#[derive(Clone, Copy, Debug)]
pub struct SurrogateView<'a> {
    n: usize,
    m: usize,
    lo: [f32; M_MAX],
    hi: [f32; M_MAX],
    u: &'a [f32],
}

impl<'a> SurrogateView<'a> {
    /// Gap components.
    pub fn n(&self) -> usize {
        self.n
    }
    /// Actuators.
    pub fn m(&self) -> usize {
        self.m
    }
    /// Column-major `U`.
    pub fn u(&self) -> &'a [f32] {
        self.u
    }
    /// Lower bounds.
    pub fn lo(&self) -> &[f32] {
        &self.lo[..self.m]
    }
    /// Upper bounds.
    pub fn hi(&self) -> &[f32] {
        &self.hi[..self.m]
    }
    /// The core's validated plant view.
    pub fn plant(&self) -> Result<Plant<'a, f32>, PlantError> {
        Plant::new(
            self.n,
            self.m,
            self.u,
            &self.lo[..self.m],
            &self.hi[..self.m],
        )
    }
}

/// Length of a surrogate blob for `n x m`.
pub const fn surrogate_blob_len(n: usize, m: usize) -> usize {
    HEADER_LEN + 8 + 8 * m + 4 * n * m
}

/// Writes a surrogate blob into `out`; returns its length. `u` is column-major `n x m`.
pub fn encode_surrogate(
    n: usize,
    m: usize,
    lo: &[f32],
    hi: &[f32],
    u: &[f32],
    out: &mut [u8],
) -> Result<usize, BlobError> {
    if n == 0 || m == 0 {
        return Err(BlobError::Shape("empty surrogate"));
    }
    if n > N_MAX || m > M_MAX {
        return Err(BlobError::Capacity("surrogate size"));
    }
    if lo.len() != m || hi.len() != m || u.len() != n * m {
        return Err(BlobError::Shape("surrogate slice lengths"));
    }
    let len = surrogate_blob_len(n, m);
    if out.len() < len {
        return Err(BlobError::BufferTooSmall(len));
    }
    let mut p = HEADER_LEN;
    for v in [n as u32, m as u32] {
        out[p..p + 4].copy_from_slice(&v.to_le_bytes());
        p += 4;
    }
    for &v in lo.iter().chain(hi).chain(u) {
        out[p..p + 4].copy_from_slice(&v.to_le_bytes());
        p += 4;
    }
    write_header(out, SURROGATE_MAGIC, SURROGATE_VERSION, len - HEADER_LEN);
    Ok(len)
}

/// Parses and validates a surrogate blob, borrowing `U` (requires 4-byte alignment).
pub fn parse_surrogate(bytes: &[u8]) -> Result<SurrogateView<'_>, BlobError> {
    let payload = read_header(bytes, SURROGATE_MAGIC, SURROGATE_VERSION)?;
    if payload.len() < 8 {
        return Err(BlobError::TooShort(bytes.len()));
    }
    let rd =
        |i: usize| u32::from_le_bytes([payload[i], payload[i + 1], payload[i + 2], payload[i + 3]]);
    let (n, m) = (rd(0) as usize, rd(4) as usize);
    if n == 0 || m == 0 {
        return Err(BlobError::Shape("empty surrogate"));
    }
    if n > N_MAX || m > M_MAX {
        return Err(BlobError::Capacity("surrogate size"));
    }
    let want = 8 + 8 * m + 4 * n * m;
    if payload.len() != want {
        return Err(BlobError::Shape("surrogate payload length != 8 + 8m + 4nm"));
    }
    let f =
        |i: usize| f32::from_le_bytes([payload[i], payload[i + 1], payload[i + 2], payload[i + 3]]);
    let mut lo = [0f32; M_MAX];
    let mut hi = [0f32; M_MAX];
    for j in 0..m {
        lo[j] = f(8 + 4 * j);
        hi[j] = f(8 + 4 * (m + j));
    }
    bounds(&lo[..m], &hi[..m])?;
    let u_bytes = &payload[8 + 8 * m..];
    let u = as_f32(u_bytes)?;
    if u.iter().any(|v| !v.is_finite()) {
        return Err(BlobError::Value("U not finite"));
    }
    Ok(SurrogateView { n, m, lo, hi, u })
}

/// Bytes at a 4-byte aligned address: what [`parse_surrogate`] needs to borrow `U` as `&[f32]`
/// in place (neither a `Vec<u8>` nor `include_bytes!` promises any alignment). The host's one
/// aligned buffer (feature `std`; the firmware includes its blobs with an aligned wrapper):
/// the simulator, the tests and the fuzz targets hold a blob in one instead of each viewing
/// `u32` storage as bytes with `unsafe`. Safe code: the buffer is 3 bytes longer than the blob
/// and the view starts at its first aligned offset (the heap buffer never moves: it is never
/// grown, and a clone is a fresh aligned copy).
#[cfg(feature = "std")]
#[derive(Debug, PartialEq, Eq)]
pub struct AlignedBlob {
    buf: std::vec::Vec<u8>,
    start: usize,
    len: usize,
}

#[cfg(feature = "std")]
impl AlignedBlob {
    /// `len` zero bytes.
    pub fn zeroed(len: usize) -> AlignedBlob {
        let buf = std::vec![0u8; len + 3];
        // At run time `align_offset` of a byte pointer is exact (< 4); the `min` only keeps the
        // view in bounds (a misaligned view would be refused by the parser, never misread).
        let start = buf.as_ptr().align_offset(4).min(3);
        AlignedBlob { buf, start, len }
    }

    /// An aligned copy of `bytes`.
    pub fn from_bytes(bytes: &[u8]) -> AlignedBlob {
        let mut b = AlignedBlob::zeroed(bytes.len());
        b.as_bytes_mut().copy_from_slice(bytes);
        b
    }

    /// The blob's bytes (4-byte aligned).
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }

    /// The blob's bytes, to write into (an encoder's output).
    pub fn as_bytes_mut(&mut self) -> &mut [u8] {
        &mut self.buf[self.start..self.start + self.len]
    }

    /// Length in bytes.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the blob is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

#[cfg(feature = "std")]
impl Clone for AlignedBlob {
    fn clone(&self) -> AlignedBlob {
        AlignedBlob::from_bytes(self.as_bytes())
    }
}

/// Borrows little-endian f32 data in place (needs 4-byte alignment and a little-endian target).
fn as_f32(b: &[u8]) -> Result<&[f32], BlobError> {
    if cfg!(target_endian = "big") {
        return Err(BlobError::Misaligned);
    }
    // SAFETY: every bit pattern is a valid f32; `align_to` only yields the middle slice at a
    // correctly aligned address and the prefix/suffix checks make sure nothing is dropped.
    let (pre, mid, post) = unsafe { b.align_to::<f32>() };
    if !pre.is_empty() || !post.is_empty() {
        return Err(BlobError::Misaligned);
    }
    Ok(mid)
}
