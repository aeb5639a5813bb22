//! The feedforward network of the paper's Figure 5: two inputs (desired
//! velocity and desired deceleration, normalised to [0, 1]), twelve sigmoid
//! hidden units, one linear output, and its gradient for feedback-error
//! learning (eqn 2).
//!
//! Sizes are static (nalgebra `SMatrix`/`SVector`), so a forward pass, the
//! gradient and an update never allocate.

use nalgebra::{SMatrix, SVector, Vector2};
use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};
use serde::{Deserialize, Serialize};

/// Number of hidden units (paper, section 2.3).
pub const HIDDEN: usize = 12;
/// Number of weights and biases.
pub const N_PARAMS: usize = HIDDEN * 2 + HIDDEN + HIDDEN + 1;

/// Input-to-hidden weights.
pub type W1 = SMatrix<f64, HIDDEN, 2>;
/// A vector over the hidden units.
pub type Hidden = SVector<f64, HIDDEN>;

/// Weights and biases of the three-layer network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Network {
    /// Input-to-hidden weights.
    pub w1: W1,
    /// Hidden biases.
    pub b1: Hidden,
    /// Hidden-to-output weights.
    pub w2: Hidden,
    /// Output bias.
    pub b2: f64,
}

/// The values of one forward pass, kept for the gradient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Forward {
    /// The normalised inputs.
    pub x: Vector2<f64>,
    /// Hidden activations, each in (0, 1).
    pub h: Hidden,
    /// The network output.
    pub y: f64,
}

/// dy/dW, in the same shape as the network.
pub type Gradient = Network;

/// The logistic function. Its exp is the `libm` crate's, computed in plain
/// IEEE arithmetic: glibc's dispatches on the CPU (an FMA variant where the
/// CPU has it), and the two differ in the last bit now and then, so a log
/// recorded on an ECU without FMA did not replay byte for byte on a
/// workstation with it (`daemon/tests/portable_math.rs`).
fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + libm::exp(-z))
}

impl Network {
    /// Every weight and bias uniform in [-1, 1], from `seed` (ChaCha8, so the
    /// same seed gives the same network on every platform).
    pub fn random(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = || {
            // 53 random bits -> [0, 1] -> [-1, 1]
            let u = (rng.next_u64() >> 11) as f64 / ((1u64 << 53) - 1) as f64;
            2.0 * u - 1.0
        };
        let mut net = Self::zeros();
        for w in net.w1.iter_mut() {
            *w = uniform();
        }
        for b in net.b1.iter_mut() {
            *b = uniform();
        }
        for w in net.w2.iter_mut() {
            *w = uniform();
        }
        net.b2 = uniform();
        net
    }

    /// The hidden layer of [`Network::random`] from `seed`, the output layer
    /// zero: `F = 0` everywhere until learning moves it, and learning can
    /// (`dF/dw2` is the hidden activations, never all zero, and each unit's
    /// own random features break the symmetry between them).
    ///
    /// felbrake's law starts here, because its `F` is a residual on top of
    /// the brake model's inverse (see `law::feedforward_share`). A random
    /// output layer is a random residual: step 1 (30 km/h) trains `F` only
    /// along its own patterns, and elsewhere it keeps its initial values. From
    /// [`Network::random`], after step 1 its share of the command was -0.21 A
    /// at the onset of a stop from 58 km/h (`V_d` 16 m/s, `G_d` 1.2 m/s^2) and
    /// +0.16 A on its plateau (12 m/s, 2.8 m/s^2), about 0.4 and 0.3 m/s^2 on
    /// that car's brake; from here, -0.02 and -0.03 A. The sweep's 1 s jerk,
    /// p50 / p95, went 0.93 / 1.96 -> 0.84 / 1.75 m/s^3 with this start.
    pub fn residual(seed: u64) -> Self {
        let mut net = Self::random(seed);
        net.w2 = Hidden::zeros();
        net.b2 = 0.0;
        net
    }

    /// All weights zero.
    pub fn zeros() -> Self {
        Self {
            w1: W1::zeros(),
            b1: Hidden::zeros(),
            w2: Hidden::zeros(),
            b2: 0.0,
        }
    }

    /// Output for normalised inputs `x`.
    pub fn forward(&self, x: Vector2<f64>) -> Forward {
        let z = self.w1 * x + self.b1;
        let h = z.map(sigmoid);
        let y = self.w2.dot(&h) + self.b2;
        Forward { x, h, y }
    }

    /// dy/dW at a forward pass (the Jacobian `∂F/∂W` of eqn 2).
    pub fn gradient(&self, fw: &Forward) -> Gradient {
        // dy/dz_i = w2_i * h_i * (1 - h_i)
        let dz = self.w2.component_mul(&fw.h.map(|h| h * (1.0 - h)));
        Gradient {
            w1: dz * fw.x.transpose(),
            b1: dz,
            w2: fw.h,
            b2: 1.0,
        }
    }

    /// `W <- W + step * g`; refused (and the network left as it was) when
    /// the result would not be finite. Returns whether it was applied.
    pub fn apply(&mut self, g: &Gradient, step: f64) -> bool {
        let next = Self {
            w1: self.w1 + g.w1 * step,
            b1: self.b1 + g.b1 * step,
            w2: self.w2 + g.w2 * step,
            b2: self.b2 + g.b2 * step,
        };
        if next.is_finite() {
            *self = next;
            true
        } else {
            false
        }
    }

    /// Every weight is finite.
    pub fn is_finite(&self) -> bool {
        self.params().iter().all(|w| w.is_finite())
    }

    /// All weights, in the order w1 (row-major), b1, w2, b2.
    pub fn params(&self) -> [f64; N_PARAMS] {
        let mut p = [0.0; N_PARAMS];
        let mut i = 0;
        for r in 0..HIDDEN {
            for c in 0..2 {
                p[i] = self.w1[(r, c)];
                i += 1;
            }
        }
        for v in self.b1.iter().chain(self.w2.iter()) {
            p[i] = *v;
            i += 1;
        }
        p[i] = self.b2;
        p
    }

    /// The network of weights in the order of [`Network::params`].
    pub fn from_params(p: &[f64; N_PARAMS]) -> Self {
        let mut n = Self::zeros();
        let mut i = 0;
        for r in 0..HIDDEN {
            for c in 0..2 {
                n.w1[(r, c)] = p[i];
                i += 1;
            }
        }
        for r in 0..HIDDEN {
            n.b1[r] = p[i];
            n.w2[r] = p[i + HIDDEN];
            i += 1;
        }
        n.b2 = p[N_PARAMS - 1];
        n
    }

    /// Euclidean distance between two networks' weights.
    pub fn distance(&self, other: &Self) -> f64 {
        self.params()
            .iter()
            .zip(other.params().iter())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt()
    }

    /// The weights as a file-format record.
    pub fn to_file(&self) -> WeightsFile {
        WeightsFile {
            format: WEIGHTS_FORMAT.to_string(),
            version: WEIGHTS_VERSION,
            hidden: HIDDEN,
            w1: (0..HIDDEN)
                .map(|r| [self.w1[(r, 0)], self.w1[(r, 1)]])
                .collect(),
            b1: self.b1.iter().copied().collect(),
            w2: self.w2.iter().copied().collect(),
            b2: self.b2,
        }
    }

    /// The weights from a file-format record, checked for shape and finiteness.
    pub fn from_file(f: &WeightsFile) -> Result<Self, WeightsError> {
        if f.format != WEIGHTS_FORMAT {
            return Err(WeightsError::Format(f.format.clone()));
        }
        if f.version != WEIGHTS_VERSION {
            return Err(WeightsError::Version(f.version));
        }
        if f.hidden != HIDDEN
            || f.w1.len() != HIDDEN
            || f.b1.len() != HIDDEN
            || f.w2.len() != HIDDEN
        {
            return Err(WeightsError::Shape {
                hidden: f.hidden,
                w1: f.w1.len(),
                b1: f.b1.len(),
                w2: f.w2.len(),
            });
        }
        let mut net = Self::zeros();
        for (r, row) in f.w1.iter().enumerate() {
            net.w1[(r, 0)] = row[0];
            net.w1[(r, 1)] = row[1];
        }
        net.b1 = Hidden::from_iterator(f.b1.iter().copied());
        net.w2 = Hidden::from_iterator(f.w2.iter().copied());
        net.b2 = f.b2;
        if !net.is_finite() {
            return Err(WeightsError::NonFinite);
        }
        if let Some((index, &value)) = net
            .params()
            .iter()
            .enumerate()
            .find(|(_, w)| w.abs() > WEIGHT_LIMIT)
        {
            return Err(WeightsError::OutOfRange { index, value });
        }
        Ok(net)
    }

    /// Serialises to the JSON weights file.
    pub fn to_json(&self) -> String {
        // A struct of numbers and strings always serialises.
        serde_json::to_string_pretty(&self.to_file()).unwrap_or_default()
    }

    /// Parses and checks a JSON weights file.
    pub fn from_json(text: &str) -> Result<Self, WeightsError> {
        let f: WeightsFile =
            serde_json::from_str(text).map_err(|e| WeightsError::Parse(e.to_string()))?;
        Self::from_file(&f)
    }
}

/// The largest magnitude of a weight a file may carry. Initial weights lie
/// in [-1, 1] and learning moves them by small steps; far beyond this a
/// sigmoid unit is saturated everywhere and the output is a constant, or
/// (near 1e308) not finite, which would leave the controller on feedback
/// alone without a word: such a file is refused, not loaded.
pub const WEIGHT_LIMIT: f64 = 1e3;

/// `format` field of a weights file.
pub const WEIGHTS_FORMAT: &str = "felbrake-weights";
/// `version` field of a weights file.
pub const WEIGHTS_VERSION: u32 = 1;

/// The weights file, as stored (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightsFile {
    /// Always [`WEIGHTS_FORMAT`].
    pub format: String,
    /// Always [`WEIGHTS_VERSION`].
    pub version: u32,
    /// Number of hidden units; must be [`HIDDEN`].
    pub hidden: usize,
    /// Input-to-hidden weights, one `[w_v, w_g]` row per hidden unit.
    pub w1: Vec<[f64; 2]>,
    /// Hidden biases.
    pub b1: Vec<f64>,
    /// Hidden-to-output weights.
    pub w2: Vec<f64>,
    /// Output bias.
    pub b2: f64,
}

/// Why a weights file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// Not JSON of the expected shape.
    #[error("not a weights file: {0}")]
    Parse(String),
    /// Wrong `format` field.
    #[error("format {0:?}, expected {WEIGHTS_FORMAT:?}")]
    Format(String),
    /// Unsupported `version`.
    #[error("version {0}, expected {WEIGHTS_VERSION}")]
    Version(u32),
    /// Wrong number of units or weights.
    #[error("shape: hidden {hidden}, w1 {w1}, b1 {b1}, w2 {w2}; expected {HIDDEN} each")]
    Shape {
        /// `hidden` field.
        hidden: usize,
        /// Rows of `w1`.
        w1: usize,
        /// Length of `b1`.
        b1: usize,
        /// Length of `w2`.
        w2: usize,
    },
    /// A weight is NaN or infinite.
    #[error("a weight is not finite")]
    NonFinite,
    /// A weight beyond [`WEIGHT_LIMIT`].
    #[error("weight {index} is {value:e}, beyond +-{WEIGHT_LIMIT:e}")]
    OutOfRange {
        /// Its index in [`Network::params`] order.
        index: usize,
        /// Its value.
        value: f64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_weights_are_uniform_in_unit_interval_and_seeded() {
        let a = Network::random(7);
        assert_eq!(a, Network::random(7));
        assert_ne!(a, Network::random(8));
        let p = a.params();
        assert!(p.iter().all(|w| (-1.0..=1.0).contains(w)));
        // Roughly centred, roughly spread over the interval.
        let mean = p.iter().sum::<f64>() / p.len() as f64;
        assert!(mean.abs() < 0.3, "mean {mean}");
        assert!(p.iter().any(|w| *w > 0.7) && p.iter().any(|w| *w < -0.7));
    }

    #[test]
    fn a_residual_network_starts_at_zero_and_learns() {
        let random = Network::random(7);
        let mut net = Network::residual(7);
        assert_eq!((net.w1, net.b1), (random.w1, random.b1));
        for x in [
            Vector2::new(0.0, 0.0),
            Vector2::new(0.4, 0.9),
            Vector2::new(1.0, 1.0),
        ] {
            assert_eq!(net.forward(x).y, 0.0);
        }
        // A step on one point moves F there, and every hidden unit learns
        // a different weight (the symmetry is broken).
        let x = Vector2::new(0.5, 0.3);
        let g = net.gradient(&net.forward(x));
        assert!(net.apply(&g, 0.1));
        assert!(net.forward(x).y > 0.0);
        let w2 = net.w2;
        assert!(
            w2.iter().zip(w2.iter().skip(1)).all(|(a, b)| a != b),
            "{w2:?}"
        );
    }

    /// Central differences against the analytic gradient, for every weight.
    #[test]
    fn gradient_matches_finite_differences() {
        let net = Network::random(3);
        for x in [
            Vector2::new(0.2, 0.9),
            Vector2::new(1.0, 0.0),
            Vector2::new(0.5, 0.5),
        ] {
            let g = net.gradient(&net.forward(x)).params();
            let base = net.params();
            for k in 0..N_PARAMS {
                let h = 1e-6;
                let mut plus = base;
                let mut minus = base;
                plus[k] += h;
                minus[k] -= h;
                let yp = Network::from_params(&plus).forward(x).y;
                let ym = Network::from_params(&minus).forward(x).y;
                let numeric = (yp - ym) / (2.0 * h);
                assert!(
                    (numeric - g[k]).abs() < 1e-7,
                    "param {k}: numeric {numeric}, analytic {}",
                    g[k]
                );
            }
        }
    }

    #[test]
    fn a_gradient_step_moves_the_output_towards_the_error() {
        let mut net = Network::random(11);
        let x = Vector2::new(0.4, 0.3);
        let before = net.forward(x);
        let g = net.gradient(&before);
        assert!(net.apply(&g, 0.01));
        assert!(net.forward(x).y > before.y);
    }

    #[test]
    fn params_round_trip() {
        let n = Network::random(9);
        assert_eq!(Network::from_params(&n.params()), n);
    }

    #[test]
    fn non_finite_updates_are_refused() {
        let mut net = Network::random(1);
        let copy = net;
        let g = net.gradient(&net.forward(Vector2::new(0.5, 0.5)));
        assert!(!net.apply(&g, f64::NAN));
        assert!(!net.apply(&g, f64::INFINITY));
        assert_eq!(net, copy);
    }

    #[test]
    fn weights_file_round_trip_and_rejections() {
        let net = Network::random(5);
        let text = net.to_json();
        assert_eq!(Network::from_json(&text).unwrap(), net);
        assert!(matches!(
            Network::from_json("{"),
            Err(WeightsError::Parse(_))
        ));
        assert!(matches!(
            Network::from_json(""),
            Err(WeightsError::Parse(_))
        ));
        let mut f = net.to_file();
        f.w2.pop();
        assert!(matches!(
            Network::from_file(&f),
            Err(WeightsError::Shape { .. })
        ));
        let mut f = net.to_file();
        f.format = "x".into();
        assert!(matches!(
            Network::from_file(&f),
            Err(WeightsError::Format(_))
        ));
        let mut f = net.to_file();
        f.b1[3] = f64::INFINITY;
        assert_eq!(Network::from_file(&f), Err(WeightsError::NonFinite));
        // JSON has no infinity; an overflowing literal is refused while parsing.
        let huge = text.replacen("\"b2\": ", "\"b2\": 1e999, \"x\": ", 1);
        assert!(matches!(
            Network::from_json(&huge),
            Err(WeightsError::Parse(_))
        ));
        // Finite but absurd (the output of +-1e308 weights is not finite):
        // refused, naming the weight.
        let mut f = net.to_file();
        f.w1[2][1] = -1e308;
        let e = Network::from_file(&f).unwrap_err();
        assert_eq!(
            e,
            WeightsError::OutOfRange {
                index: 5,
                value: -1e308
            }
        );
        assert!(e.to_string().contains("-1e308"), "{e}");
        let mut f = net.to_file();
        f.b2 = WEIGHT_LIMIT;
        assert!(Network::from_file(&f).is_ok());
    }
}
