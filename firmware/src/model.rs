//! The model built into the image: the surrogate `U` with its force bounds and the quantised
//! weight blob, copied into `OUT_DIR` by `build.rs` (from `SAPO_FIRMWARE_MODEL` or `firmware/model/`)
//! and parsed in place from flash (nothing is copied to RAM).

/// `include_bytes!` with 4-byte alignment, so that `U` can be borrowed as `&[f32]`.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

static SURROGATE: &Aligned<[u8]> =
    &Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/surrogate.bin")));
static WEIGHTS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/weights.bin"));

/// The surrogate blob (`SAPU`).
pub fn surrogate() -> &'static [u8] {
    &SURROGATE.0
}

/// The weight blob (`SAPQ`); may be empty, then the controller runs greedy.
pub fn weights() -> &'static [u8] {
    WEIGHTS
}
