//! The six felbrake messages, one struct each over its 8-byte payload.
//!
//! Each struct has the CAN ID and E2E data ID as consts, a range-checked
//! constructor taking physical values, a getter per signal, and
//! `TryFrom<&[u8]>` that checks length, checksum and ranges. Names carry the
//! unit of the value they return (`_kph`, `_m`, `_mps`, `_mpa`, `_pct`, `_a`).

use crate::error::{Error, Result};
use crate::signal::Signal;
use crate::{DLC, Message};

#[allow(clippy::too_many_arguments)] // one argument per DBC field
const fn sig(
    name: &'static str,
    start: u32,
    len: u32,
    signed: bool,
    factor: f64,
    min: f64,
    max: f64,
    unit: &'static str,
) -> Signal {
    Signal {
        name,
        start,
        len,
        signed,
        factor,
        offset: 0.0,
        min,
        max,
        unit,
    }
}

const fn flag(name: &'static str, start: u32) -> Signal {
    sig(name, start, 1, false, 1.0, 0.0, 1.0, "")
}

/// How a signal's physical value is represented in Rust.
trait Value: Copy {
    fn write(self, sig: &Signal, bytes: &mut [u8; DLC]) -> Result<()>;
    fn read(sig: &Signal, bytes: &[u8; DLC]) -> Self;
}

impl Value for f64 {
    fn write(self, sig: &Signal, bytes: &mut [u8; DLC]) -> Result<()> {
        sig.encode(bytes, self)
    }
    fn read(sig: &Signal, bytes: &[u8; DLC]) -> Self {
        sig.decode(bytes)
    }
}

impl Value for bool {
    fn write(self, sig: &Signal, bytes: &mut [u8; DLC]) -> Result<()> {
        sig.encode_bool(bytes, self);
        Ok(())
    }
    fn read(sig: &Signal, bytes: &[u8; DLC]) -> Self {
        sig.decode_bool(bytes)
    }
}

impl Value for u8 {
    fn write(self, sig: &Signal, bytes: &mut [u8; DLC]) -> Result<()> {
        sig.encode(bytes, f64::from(self))
    }
    fn read(sig: &Signal, bytes: &[u8; DLC]) -> Self {
        // A validated frame holds at most the DBC maximum, which fits u8.
        sig.raw(bytes).clamp(0, 255) as u8
    }
}

macro_rules! message {
    (
        $(#[$doc:meta])*
        $ty:ident = $name:literal, id $id:literal, data_id $did:literal, period_ms $per:literal;
        $( $(#[$fdoc:meta])* $field:ident : $fty:ty = $sig:expr; )+
    ) => {
        $(#[$doc])*
        #[derive(Clone, Copy, PartialEq, Eq, Hash)]
        pub struct $ty {
            raw: [u8; DLC],
        }

        impl $ty {
            const SIGS: &'static [Signal] = &[$($sig),+];

            /// Builds the message from physical values, each checked against
            /// its DBC range; counter and checksum are zero until an
            /// [`crate::e2e::Sender`] stamps them.
            #[allow(clippy::too_many_arguments)]
            pub fn new($($field: $fty),+) -> Result<Self> {
                let mut raw = [0u8; DLC];
                let mut i = 0usize;
                $(
                    Value::write($field, &Self::SIGS[i], &mut raw)?;
                    i += 1;
                )+
                let _ = i;
                Ok(Self { raw })
            }

            message!(@getters 0usize; $( $(#[$fdoc])* $field : $fty; )+);
        }

        impl Message for $ty {
            const ID: u32 = $id;
            const NAME: &'static str = $name;
            const DATA_ID: u16 = $did;
            const PERIOD_MS: u32 = $per;
            const SIGNALS: &'static [Signal] = Self::SIGS;

            fn as_bytes(&self) -> &[u8; DLC] {
                &self.raw
            }
            fn from_bytes_unchecked(bytes: [u8; DLC]) -> Self {
                Self { raw: bytes }
            }
        }

        impl TryFrom<&[u8]> for $ty {
            type Error = Error;
            fn try_from(data: &[u8]) -> Result<Self> {
                <Self as Message>::decode(data)
            }
        }

        impl core::fmt::Debug for $ty {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                let mut d = f.debug_struct(stringify!($ty));
                d.field("counter", &self.counter());
                $( d.field(stringify!($field), &self.$field()); )+
                d.finish()
            }
        }
    };
    (@getters $idx:expr; $(#[$fdoc:meta])* $field:ident : $fty:ty; $($rest:tt)*) => {
        $(#[$fdoc])*
        pub fn $field(&self) -> $fty {
            <$fty as Value>::read(&Self::SIGS[$idx], &self.raw)
        }
        message!(@getters $idx + 1usize; $($rest)*);
    };
    (@getters $idx:expr;) => {};
}

message! {
    /// `WHEEL_SPEEDS` (0x1A0): the four wheel speeds, from the vehicle every 10 ms.
    WheelSpeeds = "WHEEL_SPEEDS", id 0x1A0, data_id 0x0101, period_ms 10;
    /// Front left wheel speed, km/h (raw 0x1FFF, not available, is out of range).
    fl_kph: f64 = sig("WHEEL_SPEED_FL", 12, 13, false, 0.01, 0.0, 81.9, "km/h");
    /// Front right wheel speed, km/h.
    fr_kph: f64 = sig("WHEEL_SPEED_FR", 25, 13, false, 0.01, 0.0, 81.9, "km/h");
    /// Rear left wheel speed, km/h.
    rl_kph: f64 = sig("WHEEL_SPEED_RL", 38, 13, false, 0.01, 0.0, 81.9, "km/h");
    /// Rear right wheel speed, km/h.
    rr_kph: f64 = sig("WHEEL_SPEED_RR", 51, 13, false, 0.01, 0.0, 81.9, "km/h");
}

message! {
    /// `BRAKE_PRESSURE` (0x1A8): measured brake pressure, from the vehicle every 10 ms.
    BrakePressure = "BRAKE_PRESSURE", id 0x1A8, data_id 0x0102, period_ms 10;
    /// Wheel cylinder pressure, MPa.
    pressure_mpa: f64 = sig("BRAKE_PRESSURE", 16, 16, false, 0.001, 0.0, 25.0, "MPa");
}

message! {
    /// `LEAD_OBJECT` (0x1B0): the lead vehicle, from the radar every 50 ms.
    LeadObject = "LEAD_OBJECT", id 0x1B0, data_id 0x0103, period_ms 50;
    /// A lead object is tracked.
    valid: bool = flag("LEAD_VALID", 12);
    /// Distance to the lead object, m.
    distance_m: f64 = sig("LEAD_DISTANCE", 16, 16, false, 0.01, 0.0, 250.0, "m");
    /// Lead speed minus own speed, m/s (negative while closing in).
    rel_speed_mps: f64 = sig("LEAD_REL_SPEED", 32, 16, true, 0.01, -100.0, 100.0, "m/s");
}

message! {
    /// `DRIVER_INPUT` (0x1C0): arm switch and pedals, from the HMI every 100 ms.
    DriverInput = "DRIVER_INPUT", id 0x1C0, data_id 0x0104, period_ms 100;
    /// Automatic braking is armed.
    arm_switch: bool = flag("ARM_SWITCH", 12);
    /// Brake pedal pressed.
    brake_pedal: bool = flag("BRAKE_PEDAL", 13);
    /// Accelerator pedal position, %.
    accel_pedal_pct: f64 = sig("ACCEL_PEDAL", 16, 8, false, 0.4, 0.0, 100.0, "%");
}

message! {
    /// `BRAKE_CMD` (0x220): solenoid current command, from felbrake every 100 ms.
    BrakeCmd = "BRAKE_CMD", id 0x220, data_id 0x0201, period_ms 100;
    /// felbrake requests braking.
    request: bool = flag("BRAKE_REQUEST", 12);
    /// Solenoid current, A (0.1 mA resolution).
    solenoid_current_a: f64 = sig("SOLENOID_CURRENT", 16, 16, false, 0.0001, 0.0, 5.0, "A");
    /// Time over which the actuator ramps to the new current in a straight
    /// line from the one it applies, ms (0: at once).
    ramp_ms: u8 = sig("RAMP_TIME", 32, 8, false, 1.0, 0.0, 250.0, "ms");
}

message! {
    /// `BRAKE_CTRL_STATUS` (0x230): controller state and terms, from felbrake every 100 ms.
    BrakeCtrlStatus = "BRAKE_CTRL_STATUS", id 0x230, data_id 0x0202, period_ms 100;
    /// Supervisor state, see [`CtrlState`].
    state: u8 = sig("CTRL_STATE", 12, 4, false, 1.0, 0.0, 4.0, "");
    /// Fault code, see [`FaultCode`].
    fault_code: u8 = sig("FAULT_CODE", 16, 7, false, 1.0, 0.0, 10.0, "");
    /// The safety floor raised the command above the control law's.
    safety_floor: bool = flag("SAFETY_FLOOR", 23);
    /// Feedforward current, A.
    i_ff_a: f64 = sig("I_FF", 24, 12, true, 0.001, -2.048, 2.047, "A");
    /// Feedback current, A.
    i_fb_a: f64 = sig("I_FB", 36, 12, true, 0.001, -2.048, 2.047, "A");
    /// Desired velocity, km/h.
    v_desired_kph: f64 = sig("V_DESIRED", 48, 16, false, 0.01, 0.0, 655.35, "km/h");
}

impl WheelSpeeds {
    /// The four wheel speeds, front left, front right, rear left, rear right, km/h.
    pub fn all_kph(&self) -> [f64; 4] {
        [self.fl_kph(), self.fr_kph(), self.rl_kph(), self.rr_kph()]
    }
}

/// The IDs felbrake knows, in DBC order.
pub const ALL_IDS: [u32; 6] = [
    WheelSpeeds::ID,
    BrakePressure::ID,
    LeadObject::ID,
    DriverInput::ID,
    BrakeCmd::ID,
    BrakeCtrlStatus::ID,
];

/// `CTRL_STATE` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum CtrlState {
    /// Not armed; the driver is in control.
    Standby = 0,
    /// Armed, waiting for a stopped lead vehicle within planning range.
    Armed = 1,
    /// Following the minimum-jerk pattern.
    Braking = 2,
    /// Stopped and holding the car.
    Holding = 3,
    /// A fault is active.
    Fault = 4,
}

impl TryFrom<u8> for CtrlState {
    type Error = u8;
    fn try_from(v: u8) -> core::result::Result<Self, u8> {
        Ok(match v {
            0 => Self::Standby,
            1 => Self::Armed,
            2 => Self::Braking,
            3 => Self::Holding,
            4 => Self::Fault,
            other => return Err(other),
        })
    }
}

/// `FAULT_CODE` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum FaultCode {
    /// No fault.
    None = 0,
    /// No valid wheel speed within its timeout.
    WheelSpeedStale = 1,
    /// No valid driver input within its timeout.
    DriverInputStale = 2,
    /// The stop cannot be planned even at the emergency deceleration.
    PatternInfeasible = 3,
    /// A computation produced NaN or infinity.
    NonFinite = 4,
    /// An input outside what the controller can use.
    InvalidInput = 5,
    /// The CAN controller went bus-off.
    BusOff = 6,
    /// The CAN interface is down or gone.
    InterfaceDown = 7,
    /// Other CAN controller errors.
    CanError = 8,
    /// No valid lead object within its timeout.
    LeadStale = 9,
    /// No valid brake pressure within its timeout.
    PressureStale = 10,
}

impl TryFrom<u8> for FaultCode {
    type Error = u8;
    fn try_from(v: u8) -> core::result::Result<Self, u8> {
        Ok(match v {
            0 => Self::None,
            1 => Self::WheelSpeedStale,
            2 => Self::DriverInputStale,
            3 => Self::PatternInfeasible,
            4 => Self::NonFinite,
            5 => Self::InvalidInput,
            6 => Self::BusOff,
            7 => Self::InterfaceDown,
            8 => Self::CanError,
            9 => Self::LeadStale,
            10 => Self::PressureStale,
            other => return Err(other),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_signal() -> impl Iterator<Item = &'static Signal> {
        [
            WheelSpeeds::SIGNALS,
            BrakePressure::SIGNALS,
            LeadObject::SIGNALS,
            DriverInput::SIGNALS,
            BrakeCmd::SIGNALS,
            BrakeCtrlStatus::SIGNALS,
        ]
        .into_iter()
        .flatten()
    }

    #[test]
    fn dbc_ranges_fit_their_bit_fields_and_leave_e2e_bytes_alone() {
        for s in every_signal() {
            let (lo, hi) = s.raw_bounds();
            assert!(s.min / s.factor >= lo as f64 - 0.5, "{}", s.name);
            assert!(s.max / s.factor <= hi as f64 + 0.5, "{}", s.name);
            assert!(s.start >= 12 && s.start + s.len <= 64, "{}", s.name);
        }
    }

    #[test]
    fn constructors_reject_out_of_range_and_non_finite() {
        assert!(BrakeCmd::new(true, 5.0, 0).is_ok());
        assert!(matches!(
            BrakeCmd::new(true, 5.01, 0),
            Err(Error::ValueOutOfRange {
                signal: "SOLENOID_CURRENT",
                ..
            })
        ));
        assert!(BrakeCmd::new(true, -0.001, 0).is_err());
        assert!(BrakeCmd::new(true, f64::NAN, 0).is_err());
        assert!(LeadObject::new(true, 10.0, f64::INFINITY).is_err());
        assert!(BrakeCtrlStatus::new(5, 0, false, 0.0, 0.0, 0.0).is_err());
    }

    #[test]
    fn enums_round_trip() {
        for v in 0..=255u8 {
            if let Ok(s) = CtrlState::try_from(v) {
                assert_eq!(s as u8, v);
            }
            if let Ok(f) = FaultCode::try_from(v) {
                assert_eq!(f as u8, v);
            }
        }
        assert_eq!(CtrlState::try_from(5), Err(5));
        assert_eq!(FaultCode::try_from(11), Err(11));
    }
}
