//! The units a profile's signals may come in, and their conversion to and
//! from what felbrake computes in (SI; km/h where the DBC and the paper
//! use it). Each conversion is the one felbrake's own message set always
//! used (km/h to m/s divides by 3.6, MPa to Pa multiplies by 1e6), so that
//! a drive decoded through its profile gives the same bits as before.

/// What a value is, for the unit it may come in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// A speed.
    Speed,
    /// A distance.
    Distance,
    /// A pressure.
    Pressure,
    /// A pedal's travel, %.
    Travel,
    /// A current.
    Current,
    /// A time.
    Time,
    /// A flag, a state or a code: the raw value as it is.
    Plain,
}

impl Quantity {
    /// What a user writes for it.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Speed => "a speed (km/h, m/s, mph)",
            Self::Distance => "a distance (m, cm)",
            Self::Pressure => "a pressure (MPa, kPa, bar, Pa, or raw with pa_per_unit)",
            Self::Travel => "a pedal travel (%, or fraction for 0..1)",
            Self::Current => "a current (A, mA)",
            Self::Time => "a time (ms, s)",
            Self::Plain => "a plain number or flag (no unit)",
        }
    }
}

/// A unit a signal is read or written in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Unit {
    /// km/h.
    Kph,
    /// m/s.
    Mps,
    /// mph.
    Mph,
    /// m.
    Metre,
    /// cm.
    Centimetre,
    /// Pa.
    Pa,
    /// kPa.
    KPa,
    /// MPa.
    MPa,
    /// bar.
    Bar,
    /// An uncalibrated value, so many Pa each.
    Raw {
        /// Pa per unit.
        pa_per_unit: f64,
    },
    /// %.
    Percent,
    /// 0..1 for 0..100 %.
    Fraction,
    /// A.
    Ampere,
    /// mA.
    MilliAmpere,
    /// ms.
    Millisecond,
    /// s.
    Second,
    /// No unit.
    None,
}

impl Unit {
    /// The unit a DBC or profile names, for `q`: `None` if it is not one
    /// of that quantity's.
    pub fn parse(text: &str, q: Quantity, pa_per_unit: Option<f64>) -> Option<Self> {
        let t = text.trim();
        let u = match (q, t) {
            (Quantity::Speed, "km/h" | "kph" | "kmh" | "km/hr") => Self::Kph,
            (Quantity::Speed, "m/s" | "mps") => Self::Mps,
            (Quantity::Speed, "mph") => Self::Mph,
            (Quantity::Distance, "m") => Self::Metre,
            (Quantity::Distance, "cm") => Self::Centimetre,
            (Quantity::Pressure, "Pa") => Self::Pa,
            (Quantity::Pressure, "kPa") => Self::KPa,
            (Quantity::Pressure, "MPa") => Self::MPa,
            (Quantity::Pressure, "bar") => Self::Bar,
            (Quantity::Pressure, "raw") => Self::Raw {
                pa_per_unit: pa_per_unit.filter(|p| p.is_finite() && *p > 0.0)?,
            },
            (Quantity::Travel, "%") => Self::Percent,
            (Quantity::Travel, "fraction") => Self::Fraction,
            (Quantity::Current, "A") => Self::Ampere,
            (Quantity::Current, "mA") => Self::MilliAmpere,
            (Quantity::Time, "ms") => Self::Millisecond,
            (Quantity::Time, "s") => Self::Second,
            (Quantity::Plain, "") => Self::None,
            _ => return None,
        };
        Some(u)
    }

    /// A value in this unit, in felbrake's: m/s, m, Pa, %, A, ms, as it is.
    pub fn to_si(self, v: f64) -> f64 {
        match self {
            Self::Kph => v / 3.6,
            Self::Mph => v * 0.447_04,
            Self::Centimetre => v * 0.01,
            Self::KPa => v * 1e3,
            Self::MPa => v * 1e6,
            Self::Bar => v * 1e5,
            Self::Raw { pa_per_unit } => v * pa_per_unit,
            Self::Fraction => v * 100.0,
            Self::MilliAmpere => v * 1e-3,
            Self::Second => v * 1e3,
            Self::Mps | Self::Metre | Self::Pa | Self::Percent | Self::Ampere => v,
            Self::Millisecond | Self::None => v,
        }
    }

    /// A value in felbrake's unit, in this one.
    pub fn from_si(self, v: f64) -> f64 {
        match self {
            Self::Kph => v * 3.6,
            Self::Mph => v / 0.447_04,
            Self::Centimetre => v * 100.0,
            Self::KPa => v * 1e-3,
            Self::MPa => v * 1e-6,
            Self::Bar => v * 1e-5,
            Self::Raw { pa_per_unit } => v / pa_per_unit,
            Self::Fraction => v * 0.01,
            Self::MilliAmpere => v * 1e3,
            Self::Second => v * 1e-3,
            Self::Mps | Self::Metre | Self::Pa | Self::Percent | Self::Ampere => v,
            Self::Millisecond | Self::None => v,
        }
    }

    /// A speed in this unit in km/h (the unit of the wheels' plausibility
    /// limits): km/h as it is.
    pub fn to_kph(self, v: f64) -> f64 {
        match self {
            Self::Kph => v,
            other => other.to_si(v) * 3.6,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_by_quantity_and_their_conversions() {
        assert_eq!(Unit::parse("km/h", Quantity::Speed, None), Some(Unit::Kph));
        assert_eq!(Unit::parse("km/h", Quantity::Distance, None), None);
        assert_eq!(Unit::parse("rpm", Quantity::Speed, None), None);
        assert_eq!(Unit::parse("raw", Quantity::Pressure, None), None);
        assert_eq!(
            Unit::parse("raw", Quantity::Pressure, Some(2e4)),
            Some(Unit::Raw { pa_per_unit: 2e4 })
        );
        // The conversions felbrake's own message set always used, to the bit.
        let v: f64 = 30.01;
        assert_eq!(Unit::Kph.to_si(v).to_bits(), (v / 3.6).to_bits());
        assert_eq!(Unit::MPa.to_si(1.234).to_bits(), (1.234f64 * 1e6).to_bits());
        assert_eq!(Unit::Kph.to_kph(v).to_bits(), v.to_bits());
        for u in [
            Unit::Mph,
            Unit::Bar,
            Unit::Fraction,
            Unit::MilliAmpere,
            Unit::Second,
        ] {
            assert!((u.from_si(u.to_si(3.0)) - 3.0).abs() < 1e-12, "{u:?}");
        }
    }
}
