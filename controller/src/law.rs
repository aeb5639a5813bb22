//! The law while Braking: eqn 1, `I_s = K_p e + F(V_d, G_d; W)`, with the
//! feedback-error learning of eqn 2, or one of the baselines (feedback
//! alone, a fixed PID). `e` is the velocity error with the position term
//! of [`crate::plan`] added.

use nalgebra::Vector2;

use crate::config::{ControlLaw, ControllerConfig};
use crate::network::{Forward, Network};
use crate::pattern::PatternPoint;

/// The PID baseline's memory within one stop.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidState {
    /// Integral of the error, m.
    e_int_m: f64,
    /// Last error, m/s.
    e_prev_mps: Option<f64>,
}

/// The law's terms for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOut {
    /// Feedforward `F`, A.
    pub i_ff_a: f64,
    /// Feedback, A.
    pub i_fb_a: f64,
    /// The network's output was not finite: feedback only.
    pub nan_fallback: bool,
    /// The share of `F` in the command (1 in the paper's law; see
    /// [`learn`]), so that learning follows the command's own gradient.
    pub ff_share: f64,
    /// The forward pass, for the learning step.
    pub forward: Forward,
}

/// The network's inputs for a pattern point, normalised to [0, 1].
pub fn normalise(cfg: &ControllerConfig, p: &PatternPoint) -> Vector2<f64> {
    let n = &cfg.network;
    Vector2::new(
        (p.v_mps / n.v_norm_mps).clamp(0.0, 1.0),
        (p.a_mps2 / n.g_norm_mps2).clamp(0.0, 1.0),
    )
}

/// The law's proportional gain on the velocity error, A per m/s: eqn 1's
/// `K_p`, or the PID's own.
pub fn gain_a_per_mps(cfg: &ControllerConfig) -> f64 {
    match cfg.law {
        ControlLaw::Pid { kp_a_per_mps, .. } => kp_a_per_mps,
        ControlLaw::Fel | ControlLaw::FeedbackOnly => cfg.kp_a_per_mps,
    }
}

/// The law's command terms for error `e_mps` at pattern point `p`.
pub fn command(
    cfg: &ControllerConfig,
    net: &Network,
    pid: &mut PidState,
    p: &PatternPoint,
    e_mps: f64,
    dt: f64,
) -> LawOut {
    let fw = net.forward(normalise(cfg, p));
    let mut i_fb = gain_a_per_mps(cfg) * e_mps;
    let mut nan_fallback = false;
    let i_ff = match cfg.law {
        ControlLaw::Fel => {
            let i = cfg.network.output_scale_a * fw.y;
            if i.is_finite() {
                i
            } else {
                nan_fallback = true;
                0.0
            }
        }
        ControlLaw::FeedbackOnly => 0.0,
        ControlLaw::Pid {
            ki_a_per_m,
            kd_a_per_mps2,
            ..
        } => {
            let de = pid.e_prev_mps.map_or(0.0, |ep| (e_mps - ep) / dt.max(1e-6));
            let trial = i_fb + ki_a_per_m * (pid.e_int_m + e_mps * dt) + kd_a_per_mps2 * de;
            // Anti-windup: integrate only while not pushing further into a
            // saturated command.
            let saturating = (trial < 0.0 && e_mps < 0.0) || (trial > cfg.i_max_a && e_mps > 0.0);
            if !saturating {
                pid.e_int_m += e_mps * dt;
            }
            pid.e_prev_mps = Some(e_mps);
            i_fb += ki_a_per_m * pid.e_int_m + kd_a_per_mps2 * de;
            0.0
        }
    };
    LawOut {
        i_ff_a: i_ff,
        i_fb_a: if i_fb.is_finite() { i_fb } else { 0.0 },
        nan_fallback,
        ff_share: 1.0,
        forward: fw,
    }
}

/// Eqn 2 once: `W <- W + eta (dF/dW)^T I_fb`, with `F` in amperes. Returns
/// false (weights unchanged) when the update is not finite.
///
/// Bounded gain (felbrake's law, `gap_feedback`): one step changes `F` at
/// the current inputs by `k I_fb` with `k = eta s^2 |dy/dW|^2` (`s` the
/// output scale), so learning acts on the loop like an integrator of
/// `I_fb = K_p e` with gain `k K_p / dt`. Its zero must stay well below the
/// velocity loop's crossover (1.6 to 3.8 rad/s, see [`crate::plan`]):
/// `k` is capped at `learn_gain_max` (0.05: 0.5 rad/s at `K_p = 1`,
/// 100 ms), whatever `eta` and `s` are. The paper's law (`gap_feedback`
/// off) takes eqn 2 as it stands.
///
/// In felbrake's law the command carries `sigma F` rather than `F`
/// (`sigma = ff_share`, see [`feedforward_share`]), so its gradient is
/// `sigma dF/dW`: the step and the gain bound use it.
pub fn learn(cfg: &ControllerConfig, net: &mut Network, out: &LawOut) -> bool {
    let g = net.gradient(&out.forward);
    let s = cfg.network.output_scale_a * out.ff_share;
    let mut step = cfg.eta * s * out.i_fb_a;
    if cfg.gap_feedback {
        let g2 = g.w1.norm_squared() + g.b1.norm_squared() + g.w2.norm_squared() + g.b2 * g.b2;
        let k = cfg.eta * s * s * g2;
        if k > cfg.learn_gain_max {
            step *= cfg.learn_gain_max / k;
        }
    }
    net.apply(&g, step)
}

/// The weights a fresh network of `cfg`'s law starts from, drawn from
/// `seed`: in felbrake's law (`gap_feedback`) [`Network::residual`], `F =
/// 0`, since its `F` is a residual on the brake model's inverse; in the
/// paper's, [`Network::random`], the whole feedforward.
pub fn initial_network(cfg: &ControllerConfig, seed: u64) -> Network {
    if cfg.gap_feedback {
        Network::residual(seed)
    } else {
        Network::random(seed)
    }
}

/// The network's share of the command in felbrake's law, `sigma = G_d /
/// g_norm` within [0, 1].
///
/// The brake model's inverse carries the bulk of the feedforward; what it
/// misses (the hysteresis, the lags, a brake model still converging) grows
/// with the pressure, that is with `G_d`. Scaled by `sigma`, the network
/// adds nothing where the pattern asks for no deceleration (T0, the end of
/// the stop), so it cannot learn a constant offset that delays the onset
/// of braking (the step-2 weights had learned `F(V_d, 0) = -0.5 A`, which
/// held the command below the actuator's threshold until `G_d` reached
/// about 0.8 m/s^2), and its gradients at different points of a stop are
/// weighted by how hard the brake works there.
pub fn feedforward_share(cfg: &ControllerConfig, p: &PatternPoint) -> f64 {
    let g = cfg.network.g_norm_mps2;
    if g > 0.0 && p.a_mps2.is_finite() {
        (p.a_mps2 / g).clamp(0.0, 1.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(v_mps: f64, a_mps2: f64) -> PatternPoint {
        PatternPoint {
            v_mps,
            a_mps2,
            s_m: 0.0,
        }
    }

    #[test]
    fn the_networks_share_grows_with_g_d_from_zero() {
        let cfg = ControllerConfig::default();
        let g = cfg.network.g_norm_mps2;
        assert_eq!(feedforward_share(&cfg, &at(8.0, 0.0)), 0.0);
        assert!((feedforward_share(&cfg, &at(8.0, 0.5 * g)) - 0.5).abs() < 1e-12);
        assert_eq!(feedforward_share(&cfg, &at(8.0, 2.0 * g)), 1.0);
        assert_eq!(feedforward_share(&cfg, &at(8.0, f64::NAN)), 0.0);
    }

    #[test]
    fn learning_follows_the_gradient_of_the_share_it_has() {
        // Eqn 2 on sigma F: the step is sigma times the paper's, as long as
        // the gain bound does not bind (a small eta).
        let cfg = ControllerConfig {
            eta: 1e-5,
            ..ControllerConfig::default()
        };
        let net = Network::random(3);
        let p = at(6.0, 1.0);
        let mut pid = PidState::default();
        let mut out = command(&cfg, &net, &mut pid, &p, 0.4, 0.1);
        out.ff_share = feedforward_share(&cfg, &p);
        let mut learned = net;
        assert!(learn(&cfg, &mut learned, &out));
        let mut expect = net;
        let step = cfg.eta * cfg.network.output_scale_a * out.ff_share * out.i_fb_a;
        expect.apply(&net.gradient(&out.forward), step);
        assert!(learned.distance(&expect) < 1e-15);
        assert!(learned.distance(&net) > 0.0);
    }
}
