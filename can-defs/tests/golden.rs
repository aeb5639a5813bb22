//! The Rust message set against cantools' encoding of the same DBC
//! (`vectors.json`, made by `gen_vectors.py`), and against the DBC text.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use can_defs::e2e::{RxKind, stamp};
use can_defs::{
    BrakeCmd, BrakeCtrlStatus, BrakePressure, DriverInput, LeadObject, Message, Signal, WheelSpeeds,
};
use serde_json::Value;

fn vectors() -> Vec<Value> {
    let text = include_str!("vectors.json");
    let doc: Value = serde_json::from_str(text).expect("vectors.json parses");
    doc["vectors"].as_array().expect("vectors array").clone()
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

fn check<M: Message>(v: &Value) {
    let data = hex(v["data"].as_str().expect("data"));
    assert_eq!(v["id"].as_u64(), Some(u64::from(M::ID)), "{}", M::NAME);
    match v["expect"].as_str().expect("expect") {
        "ok" => {
            assert_eq!(v["data_id"].as_u64(), Some(u64::from(M::DATA_ID)));
            assert_eq!(v["period_ms"].as_u64(), Some(u64::from(M::PERIOD_MS)));
            let signals = v["signals"].as_object().expect("signals");
            assert_eq!(signals.len(), M::SIGNALS.len(), "{}: signal count", M::NAME);
            // bytes -> physical
            let msg = M::decode(&data).unwrap_or_else(|e| panic!("{}: {e}", M::NAME));
            assert_eq!(
                u64::from(msg.counter()),
                v["counter"].as_u64().expect("counter")
            );
            let bytes = msg.into_bytes();
            let mut rebuilt = [0u8; 8];
            for s in M::SIGNALS {
                let want = signals[s.name].as_f64().expect("signal value");
                let got = s.decode(&bytes);
                assert!(
                    (got - want).abs() <= s.factor / 2.0,
                    "{}.{}: decoded {got}, cantools {want}",
                    M::NAME,
                    s.name
                );
                // physical -> bytes
                s.encode(&mut rebuilt, want).expect("in range");
            }
            let counter = u8::try_from(v["counter"].as_u64().expect("counter")).expect("u8");
            let stamped = stamp(M::decode(&data).expect("valid"), counter);
            let ours = stamp(<M as Message>::from_bytes_unchecked(rebuilt), counter);
            assert_eq!(ours.into_bytes()[..], data[..], "{}: encoding", M::NAME);
            assert_eq!(stamped.checksum(), data[0], "{}: checksum", M::NAME);
        }
        other => {
            let kind = match M::decode(&data) {
                Ok(_) => RxKind::Ok,
                Err(e) => can_defs::e2e::RxError::from(e).kind(),
            };
            let want = match other {
                "bad_checksum" => RxKind::BadChecksum,
                "wrong_length" => RxKind::WrongLength,
                "out_of_range" => RxKind::OutOfRange,
                x => panic!("unknown expectation {x}"),
            };
            assert_eq!(kind, want, "{} {:?}", M::NAME, v);
        }
    }
}

#[test]
fn rust_matches_cantools_vectors() {
    let vs = vectors();
    assert!(vs.len() > 60, "too few vectors: {}", vs.len());
    let mut seen = std::collections::BTreeSet::new();
    for v in &vs {
        let name = v["message"].as_str().expect("message");
        seen.insert(name.to_string());
        match name {
            "WHEEL_SPEEDS" => check::<WheelSpeeds>(v),
            "BRAKE_PRESSURE" => check::<BrakePressure>(v),
            "LEAD_OBJECT" => check::<LeadObject>(v),
            "DRIVER_INPUT" => check::<DriverInput>(v),
            "BRAKE_CMD" => check::<BrakeCmd>(v),
            "BRAKE_CTRL_STATUS" => check::<BrakeCtrlStatus>(v),
            other => panic!("the DBC has a message the crate lacks: {other}"),
        }
    }
    assert_eq!(seen.len(), 6);
}

/// One `SG_` line of the DBC, parsed just enough to compare.
#[derive(Debug)]
struct DbcSignal {
    name: String,
    start: u32,
    len: u32,
    signed: bool,
    factor: f64,
    min: f64,
    max: f64,
    unit: String,
}

fn parse_sg(line: &str) -> DbcSignal {
    // SG_ NAME : start|len@1+ (factor,offset) [min|max] "unit" RX
    let rest = line.trim().strip_prefix("SG_ ").expect("SG_");
    let (name, rest) = rest.split_once(" : ").expect("colon");
    let (layout, rest) = rest.split_once(' ').expect("layout");
    let (start, rest_l) = layout.split_once('|').expect("|");
    let (len, order) = rest_l.split_once('@').expect("@");
    let (scale, rest) = rest.split_once(") ").expect("scale");
    let (factor, offset) = scale.trim_start_matches('(').split_once(',').expect(",");
    assert!(
        offset.parse::<f64>().expect("offset").abs() < 1e-12,
        "{name}"
    );
    let (range, rest) = rest.split_once("] ").expect("range");
    let (min, max) = range.trim_start_matches('[').split_once('|').expect("|");
    let unit = rest.split('"').nth(1).unwrap_or("");
    assert!(
        order.starts_with('1'),
        "{name}: felbrake is Intel throughout"
    );
    DbcSignal {
        name: name.to_string(),
        start: start.parse().expect("start"),
        len: len.parse().expect("len"),
        signed: order.ends_with('-'),
        factor: factor.parse().expect("factor"),
        min: min.parse().expect("min"),
        max: max.parse().expect("max"),
        unit: unit.to_string(),
    }
}

fn compare<M: Message>(dbc: &str) {
    let id_line = format!("BO_ {} {}: 8 ", M::ID, M::NAME);
    let start = dbc
        .find(&id_line)
        .unwrap_or_else(|| panic!("{} not in DBC", M::NAME));
    let sgs: Vec<DbcSignal> = dbc[start..]
        .lines()
        .skip(1)
        .take_while(|l| l.trim_start().starts_with("SG_"))
        .map(parse_sg)
        .filter(|s| s.name != "CHECKSUM" && s.name != "COUNTER")
        .collect();
    assert_eq!(sgs.len(), M::SIGNALS.len(), "{}", M::NAME);
    for (d, s) in sgs.iter().zip(M::SIGNALS) {
        let r: &Signal = s;
        assert_eq!(d.name, r.name);
        assert_eq!(
            (d.start, d.len, d.signed),
            (r.start, r.len, r.signed),
            "{}",
            r.name
        );
        assert!((d.factor - r.factor).abs() < 1e-12, "{}", r.name);
        assert!(
            (d.min - r.min).abs() < 1e-9 && (d.max - r.max).abs() < 1e-9,
            "{}",
            r.name
        );
        assert_eq!(d.unit, r.unit, "{}", r.name);
    }
    let period = format!("BA_ \"GenMsgCycleTime\" BO_ {} {};", M::ID, M::PERIOD_MS);
    assert!(dbc.contains(&period), "{}: period", M::NAME);
    let data_id = format!("BA_ \"E2E_DataID\" BO_ {} {};", M::ID, M::DATA_ID);
    assert!(dbc.contains(&data_id), "{}: data id", M::NAME);
}

#[test]
fn rust_layout_matches_dbc_text() {
    let dbc = include_str!("../felbrake.dbc");
    compare::<WheelSpeeds>(dbc);
    compare::<BrakePressure>(dbc);
    compare::<LeadObject>(dbc);
    compare::<DriverInput>(dbc);
    compare::<BrakeCmd>(dbc);
    compare::<BrakeCtrlStatus>(dbc);
    assert_eq!(
        dbc.matches("\nBO_ ").count(),
        6,
        "a message the crate lacks"
    );
}
