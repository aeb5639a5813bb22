//! Latency statistics without allocation in the loop: a fixed histogram of
//! 1 µs buckets up to 10 ms, then 100 µs buckets up to 1 s (and one
//! overflow bucket), exact min and max. 80 KB, locked in memory with the
//! rest, so small matters.

/// 1 µs buckets below this, ns.
const FINE_NS: i64 = 10_000_000;
const FINE: usize = 10_000;
/// 100 µs buckets from `FINE_NS` to 1 s.
const COARSE_NS: i64 = 100_000;
const COARSE: usize = 9_900;
const BUCKETS: usize = FINE + COARSE;

fn bucket(ns: i64) -> usize {
    let ns = ns.max(0);
    if ns < FINE_NS {
        (ns / 1000) as usize
    } else {
        FINE + ((ns - FINE_NS) / COARSE_NS) as usize
    }
}

/// The upper edge of a bucket, ns.
fn upper_edge(b: usize) -> i64 {
    if b < FINE {
        (b as i64 + 1) * 1000
    } else {
        FINE_NS + ((b - FINE) as i64 + 1) * COARSE_NS
    }
}

/// A distribution of durations, ns.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Vec<u32>,
    overflow: u64,
    n: u64,
    min_ns: i64,
    max_ns: i64,
    sum_ns: i128,
}

/// Percentiles of a [`Histogram`], ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Percentiles {
    /// Samples.
    pub n: u64,
    /// Smallest.
    pub min_ns: i64,
    /// Median (to 1 µs).
    pub p50_ns: i64,
    /// 99th percentile (to 1 µs).
    pub p99_ns: i64,
    /// 99.9th percentile (to 1 µs).
    pub p999_ns: i64,
    /// Largest.
    pub max_ns: i64,
    /// Mean.
    pub mean_ns: i64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// An empty histogram (allocates its buckets once, here).
    pub fn new() -> Self {
        Self {
            counts: vec![0; BUCKETS],
            overflow: 0,
            n: 0,
            min_ns: i64::MAX,
            max_ns: i64::MIN,
            sum_ns: 0,
        }
    }

    /// Adds a sample; negative samples (early wake-ups) count in bucket 0.
    pub fn record(&mut self, ns: i64) {
        self.n += 1;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
        self.sum_ns += i128::from(ns);
        match self.counts.get_mut(bucket(ns)) {
            Some(c) => *c = c.saturating_add(1),
            None => self.overflow += 1,
        }
    }

    fn quantile(&self, q: f64) -> i64 {
        let rank = ((self.n as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (b, &c) in self.counts.iter().enumerate() {
            seen += u64::from(c);
            if seen >= rank {
                // The bucket's upper edge, but never past the true maximum.
                return upper_edge(b).min(self.max_ns);
            }
        }
        self.max_ns
    }

    /// The summary figures.
    pub fn percentiles(&self) -> Percentiles {
        if self.n == 0 {
            return Percentiles::default();
        }
        Percentiles {
            n: self.n,
            min_ns: self.min_ns,
            p50_ns: self.quantile(0.5),
            p99_ns: self.quantile(0.99),
            p999_ns: self.quantile(0.999),
            max_ns: self.max_ns,
            mean_ns: (self.sum_ns / i128::from(self.n)) as i64,
        }
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let us = |ns: i64| ns as f64 / 1000.0;
        write!(
            f,
            "n {} min {:.1} p50 {:.0} p99 {:.0} p99.9 {:.0} max {:.1} mean {:.1} (µs)",
            self.n,
            us(self.min_ns),
            us(self.p50_ns),
            us(self.p99_ns),
            us(self.p999_ns),
            us(self.max_ns),
            us(self.mean_ns)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = Histogram::new();
        for us in 1..=1000i64 {
            h.record(us * 1000 - 500);
        }
        let p = h.percentiles();
        assert_eq!(p.n, 1000);
        assert_eq!(p.min_ns, 500);
        assert_eq!(p.max_ns, 999_500);
        assert_eq!(p.p50_ns, 500_000);
        assert_eq!(p.p99_ns, 990_000);
        assert_eq!(p.p999_ns, 999_000);
        h.record(5_000_000_000);
        assert_eq!(h.percentiles().max_ns, 5_000_000_000);
        // Past 10 ms the buckets are 100 µs wide.
        let mut h = Histogram::new();
        for k in 0..100i64 {
            h.record(20_000_000 + k * 1000);
        }
        h.record(35_050_000);
        let p = h.percentiles();
        // One bucket, 20.0 to 20.1 ms: its upper edge (20.1 ms) for p50 and
        // p99; the lone 35.05 ms sample is the 35.1 ms bucket, capped at the max.
        assert_eq!(p.p50_ns, 20_100_000);
        assert_eq!(p.p99_ns, 20_100_000);
        assert_eq!(p.p999_ns, 35_050_000);
        assert_eq!(bucket(999_999_999), BUCKETS - 1);
        assert!(upper_edge(BUCKETS - 1) >= 1_000_000_000);
        assert_eq!(Histogram::new().percentiles(), Percentiles::default());
    }
}
