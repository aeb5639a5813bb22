//! The run-time DBC reader and bit layouts against cantools, on the DBC
//! files of every vehicle profile under `profiles/` (`profile_vectors.json`,
//! made by `gen_profile_vectors.py`): every signal of every message a
//! profile names, decoded from random payloads to the same physical value,
//! encoded back to the same bits; Toyota's checksum as opendbc defines it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::path::Path;

use can_defs::dbc::Database;
use can_defs::integrity::toyota_checksum;
use can_defs::profile::Vehicle;
use serde_json::Value;

fn hex(s: &str) -> [u8; 8] {
    let mut b = [0u8; 8];
    for (k, out) in b.iter_mut().enumerate().take(s.len() / 2) {
        *out = u8::from_str_radix(&s[2 * k..2 * k + 2], 16).expect("hex");
    }
    b
}

fn profiles() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles")
}

/// Each bus's DBC files of a profile, read as felbrake reads them.
fn buses(profile: &str) -> BTreeMap<String, Database> {
    let dir = profiles().join(profile);
    let spec: toml::Table =
        toml::from_str(&std::fs::read_to_string(dir.join("profile.toml")).unwrap()).unwrap();
    let mut out = BTreeMap::new();
    for bus in spec["bus"].as_array().unwrap() {
        let mut db: Option<Database> = None;
        for f in bus["dbc"].as_array().unwrap() {
            let f = f.as_str().unwrap();
            let one = Database::parse(f, &std::fs::read_to_string(dir.join(f)).unwrap()).unwrap();
            match db.as_mut() {
                Some(d) => d.merge(one).unwrap(),
                None => db = Some(one),
            }
        }
        out.insert(bus["name"].as_str().unwrap().to_string(), db.unwrap());
    }
    out
}

#[test]
fn every_profile_signal_decodes_and_encodes_as_cantools_does() {
    let vectors: Vec<Value> =
        serde_json::from_str(include_str!("profile_vectors.json")).expect("vectors parse");
    assert!(vectors.len() >= 400, "{} vectors", vectors.len());
    let mut dbs: BTreeMap<String, BTreeMap<String, Database>> = BTreeMap::new();
    let (mut signals, mut checksums) = (0, 0);
    for v in &vectors {
        let profile = v["profile"].as_str().unwrap();
        let db = dbs
            .entry(profile.to_string())
            .or_insert_with(|| buses(profile));
        let name = v["message"].as_str().unwrap();
        let m = db[v["bus"].as_str().unwrap()]
            .message(name)
            .unwrap_or_else(|| panic!("{name} not in the bus's DBC"));
        assert_eq!(Some(u64::from(m.id)), v["id"].as_u64(), "{name}");
        let data = hex(v["data"].as_str().unwrap());
        for (sig, want) in v["signals"].as_object().unwrap() {
            let want = want.as_f64().unwrap();
            let s = m.signal(sig).unwrap();
            let layout = s.layout.as_ref().unwrap();
            let got = layout.decode(&data);
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                "{name}.{sig} of {}: felbrake {got}, cantools {want}",
                v["data"]
            );
            let mut again = data;
            layout.encode(&mut again, want);
            assert_eq!(again, data, "{name}.{sig} = {want} re-encoded");
            signals += 1;
        }
        if let Some(sum) = v.get("toyota_checksum") {
            let len = m.len;
            assert_eq!(
                Some(u64::from(toyota_checksum(m.id, &data[..len]))),
                sum.as_u64(),
                "{name} {}",
                v["data"]
            );
            checksums += 1;
        }
    }
    assert!(
        signals > 2000 && checksums > 100,
        "{signals} signals, {checksums} checksums"
    );
}

#[test]
fn every_profile_builds() {
    for e in std::fs::read_dir(profiles()).unwrap() {
        let p = e.unwrap().path().join("profile.toml");
        if p.exists() {
            let v = Vehicle::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            assert!(!v.inputs.is_empty(), "{}", p.display());
        }
    }
}
