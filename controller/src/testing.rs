//! Helpers of the unit tests.

/// A uniform stream in [0, 1) from `seed` (xorshift64): the tests' noise,
/// the same on every machine.
pub(crate) fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
    move || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    }
}
