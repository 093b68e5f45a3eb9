//! Small summaries of measured figures shared by the benchmarks (`sapo bench lp`, the
//! planner's grid in [`crate::search`]).

/// The median of `v` (sorted in place; NaN sorts last); NaN for an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        return f64::NAN;
    }
    let k = v.len();
    if k % 2 == 1 {
        v[k / 2]
    } else {
        0.5 * (v[k / 2 - 1] + v[k / 2])
    }
}
