//! The output guard, the last step of every cycle: never NaN, within
//! [0, i_max], and no faster than the slew limit.

use crate::supervisor::Flags;

/// Clamps `i_a` to [0, `i_max_a`] and moves from `i_prev_a` by at most
/// `slew_a_per_s * dt`; sets the flags it acted on.
pub fn guard(
    i_a: f64,
    i_prev_a: f64,
    i_max_a: f64,
    slew_a_per_s: f64,
    dt: f64,
    flags: &mut Flags,
) -> f64 {
    let i = if i_a.is_finite() { i_a } else { 0.0 };
    let clamped = i.clamp(0.0, i_max_a);
    flags.saturated |= clamped != i;
    let max_step = slew_a_per_s * dt;
    let limited = clamped.clamp(i_prev_a - max_step, i_prev_a + max_step);
    flags.slew_limited |= limited != clamped;
    limited
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamps_limits_and_never_nan() {
        let mut f = Flags::default();
        assert_eq!(guard(3.0, 1.9, 2.0, 8.0, 0.1, &mut f), 2.0);
        assert!(f.saturated && !f.slew_limited);
        let mut f = Flags::default();
        assert!((guard(2.0, 0.0, 2.0, 8.0, 0.1, &mut f) - 0.8).abs() < 1e-12);
        assert!(f.slew_limited && !f.saturated);
        let mut f = Flags::default();
        assert_eq!(guard(f64::NAN, 0.0, 2.0, 8.0, 0.1, &mut f), 0.0);
        assert_eq!(guard(-1.0, 0.0, 2.0, 8.0, 0.1, &mut f), 0.0);
    }
}
