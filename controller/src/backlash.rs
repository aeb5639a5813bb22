//! The inverse of the actuator's hysteresis (Figure 13): the command that
//! gives the law's pressure whichever way the current last moved.
//!
//! The brake unit's pressure follows a play (backlash) operator of the
//! solenoid current: its position `q` moves only when the current leaves
//! the band `[q - h/2, q + h/2]`, and the pressure is the static curve of
//! `q`. A law that computes the current of the rising branch `u` (the
//! brake model's `current_for`, plus the feedback) therefore gets nothing
//! from the first `h` of any reversal: after a release, more braking is
//! felt only once the command has climbed back through the whole band.
//! Near the stop, where the feedback's corrections are a few tenths of an
//! ampere, that dead band is the difference between stopping at the point
//! and creeping past it.
//!
//! The inverse keeps a copy of the play operator, fed with what was sent,
//! and maps `u` to the command that puts the play where `u` would on the
//! rising branch: `u` itself when the play must rise, `u - h` when it must
//! fall, and, within `deadband_a` of where it is, a command inside the band
//! that leaves it there (so that noise does not make it jump across the
//! band and back). Jumps across the band move no pressure: they only take
//! up the play.

/// The controller's copy of the actuator's play operator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backlash {
    /// Full width of the band, A.
    h_a: f64,
    /// Where the play is, A (the rising branch's current minus `h/2`).
    q_a: f64,
}

impl Backlash {
    /// At rest: the play at its lowest, as the actuator starts.
    pub fn new(h_a: f64) -> Self {
        let h = if h_a.is_finite() { h_a.max(0.0) } else { 0.0 };
        Self {
            h_a: h,
            q_a: -h / 2.0,
        }
    }

    /// Where the play is, A.
    pub fn position_a(&self) -> f64 {
        self.q_a
    }

    /// The rising branch's current that gives the pressure the play holds
    /// now, A.
    pub fn rising_current_a(&self) -> f64 {
        self.q_a + self.h_a / 2.0
    }

    /// Follows the current actually sent.
    pub fn observe(&mut self, i_sent_a: f64) {
        if !i_sent_a.is_finite() {
            return;
        }
        let half = self.h_a / 2.0;
        let i = i_sent_a.max(0.0);
        if i > self.q_a + half {
            self.q_a = i - half;
        } else if i < self.q_a - half {
            self.q_a = i + half;
        }
    }

    /// The command for the rising-branch current `u_a`, given the last
    /// command `i_prev_a`.
    pub fn command(&self, u_a: f64, i_prev_a: f64, deadband_a: f64) -> f64 {
        if !u_a.is_finite() {
            return u_a;
        }
        let half = self.h_a / 2.0;
        let q_want = u_a - half;
        if q_want > self.q_a + deadband_a {
            u_a
        } else if q_want < self.q_a - deadband_a {
            u_a - self.h_a
        } else {
            i_prev_a.clamp(self.q_a - half, self.q_a + half)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The actuator's play operator, as the plant has it.
    fn play(q: &mut f64, i: f64, h: f64) {
        if i > *q + h / 2.0 {
            *q = i - h / 2.0;
        } else if i < *q - h / 2.0 {
            *q = i + h / 2.0;
        }
    }

    #[test]
    fn the_play_follows_the_wanted_current_both_ways() {
        // Up to 1 A, down to 0.5 A, up again by 0.1 A: with the inverse the
        // plant's play is where the rising branch of u would put it, every
        // step, including right after each reversal.
        let h = 0.2;
        let mut b = Backlash::new(h);
        let (mut q_plant, mut prev) = (-h / 2.0, 0.0);
        let mut us: Vec<f64> = (0..=10).map(|k| 0.1 * f64::from(k)).collect();
        us.extend((0..=5).map(|k| 1.0 - 0.1 * f64::from(k)));
        us.extend([0.6, 0.7]);
        for u in us {
            let i = b.command(u, prev, 1e-6);
            play(&mut q_plant, i, h);
            b.observe(i);
            prev = i;
            assert!(
                (q_plant - (u - h / 2.0)).abs() < 1e-12,
                "u {u}: play {q_plant}"
            );
            assert_eq!(b.position_a(), q_plant);
            assert!((b.rising_current_a() - u).abs() < 1e-12);
        }
    }

    #[test]
    fn within_the_deadband_it_leaves_the_play_alone() {
        let mut b = Backlash::new(0.2);
        b.observe(1.0);
        let q = b.position_a();
        for u in [1.0, 1.01, 0.99, 1.005] {
            let i = b.command(u, 1.0, 0.02);
            b.observe(i);
            assert_eq!(b.position_a(), q, "u {u}");
        }
        // Without hysteresis the inverse is the identity.
        let b = Backlash::new(0.0);
        assert_eq!(b.command(0.7, 0.2, 0.0), 0.7);
        assert!(Backlash::new(0.2).command(f64::NAN, 0.0, 0.0).is_nan());
    }
}
