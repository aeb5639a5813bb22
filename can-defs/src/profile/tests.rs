use super::*;

#[test]
fn the_built_in_profile_builds() {
    let v = Vehicle::felbrake();
    assert_eq!(v.buses.len(), 1);
    assert_eq!(v.inputs.len(), 4);
    assert_eq!(v.input_index(0, 0x1A0), Some(0));
    assert_eq!(v.input_index(0, 0x220), None);
    assert_eq!(v.input_index(1, 0x1A0), None);
    assert_eq!(v.output.cmd.id, 0x220);
}

fn toyota() -> Result<Vehicle, ProfileError> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018");
    Vehicle::load(&dir.join("profile.toml"))
}

#[test]
fn the_toyota_profile_builds() {
    let v = toyota().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(v.buses.len(), 2);
    // 1 wheel speeds + 32 track messages + PCM_CRUISE_2 + GAS_PEDAL.
    assert_eq!(
        v.inputs.len(),
        35,
        "{:#?}",
        v.inputs.iter().map(|i| &i.name).collect::<Vec<_>>()
    );
    let w = &v.inputs[v.input_index(0, 0xAA).unwrap()];
    assert_eq!(
        (w.name.as_str(), w.period_ms, w.faults.len()),
        ("WHEEL_SPEEDS", 12, 4)
    );
    assert_eq!(w.protection.checksum, Checksum::None);
    let t = &v.inputs[v.input_index(1, 0x220).unwrap()];
    assert!(
        matches!(
            t.role,
            Role::TrackB {
                slot: 0,
                score: Some(_)
            }
        ),
        "{t:?}"
    );
    assert_eq!(t.protection.checksum, Checksum::Toyota);
    assert_eq!(
        v.input_index(0, 0x220),
        None,
        "0x220 on the powertrain is nothing felbrake reads"
    );
    assert_eq!(
        (v.output.bus, v.output.cmd.id, v.output.status.id),
        (0, 0x2F0, 0x2F1)
    );
    let tr = v.tracks.unwrap();
    assert_eq!((tr.count, tr.confirm_frames, tr.scored), (16, 3, true));
}

fn toyota_text() -> String {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018");
    std::fs::read_to_string(dir.join("profile.toml")).unwrap()
}

/// The Toyota profile's sources, `edit` applied to the profile's text.
fn toyota_edited(edit: impl Fn(&str) -> String) -> Result<Vehicle, ProfileError> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018");
    let read = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap();
    let profile = edit(&read("profile.toml"));
    let mut dbcs = Vec::new();
    for n in [
        "toyota_nodsu_pt_generated.dbc",
        "felbrake_actuator.dbc",
        "toyota_adas.dbc",
    ] {
        dbcs.push((n.to_string(), read(n)));
    }
    dbcs.push(("felbrake.dbc".into(), FELBRAKE_DBC.into()));
    Vehicle::from_sources(Sources {
        profile_name: "car.toml".into(),
        profile,
        dbcs,
    })
}

fn error(r: Result<Vehicle, ProfileError>) -> String {
    match r {
        Ok(_) => panic!("built"),
        Err(e) => e.to_string(),
    }
}

fn line_of(text: &str, needle: &str) -> usize {
    text.lines().position(|l| l.contains(needle)).unwrap() + 1
}

#[test]
fn a_name_the_dbc_lacks_is_refused_with_the_profile_s_line_and_a_suggestion() {
    let e = error(toyota_edited(|t| {
        t.replace(
            "message = \"WHEEL_SPEEDS\"\nwheels",
            "message = \"WHEEL_SPEED\"\nwheels",
        )
    }));
    let line = line_of(&toyota_text(), "message = \"WHEEL_SPEEDS\"");
    assert!(
        e.contains(&format!("car.toml:{line}: no message WHEEL_SPEED on bus pt (in toyota_nodsu_pt_generated.dbc, felbrake_actuator.dbc) (did you mean WHEEL_SPEEDS?)")),
        "{e}"
    );
    let e = error(toyota_edited(|t| {
        t.replace("signal = \"MAIN_ON\"", "signal = \"MAIN_SWITCH\"")
    }));
    assert!(
        e.contains(": message PCM_CRUISE_2 has no signal MAIN_SWITCH"),
        "{e}"
    );
    let e = error(toyota_edited(|t| {
        t.replace("bus = \"radar\"\ncount", "bus = \"radr\"\ncount")
    }));
    assert!(
        e.contains("no bus radr in this profile (its buses: pt, radar) (did you mean radar?)"),
        "{e}"
    );
}

#[test]
fn a_unit_that_does_not_convert_is_refused() {
    let e = error(toyota_edited(|t| {
        t.replace("wheels = [", "unit = \"rpm\"\nwheels = [")
    }));
    assert!(
        e.contains(
            "WHEEL_SPEEDS.WHEEL_SPEED_FL is in \"rpm\", which is not a speed (km/h, m/s, mph)"
        ),
        "{e}"
    );
    let e = error(toyota_edited(|t| {
        t.replace("# [brake_pressure]\n# bus = \"pt\"\n# message = \"BRAKE_MODULE\"\n# signal = \"BRAKE_PRESSURE\"\n# unit = \"raw\"", "[brake_pressure]\nbus = \"pt\"\nmessage = \"BRAKE_MODULE\"\nsignal = \"BRAKE_PRESSURE\"\nunit = \"raw\"")
    }));
    assert!(e.contains("unit raw needs pa_per_unit"), "{e}");
}

#[test]
fn an_output_on_an_identifier_of_the_bus_is_refused() {
    // felbrake's own message set on the Toyota's powertrain: its status
    // would go out on BRAKE_2's 0x230.
    let e = error(toyota_edited(|t| {
        t.replace("\"felbrake_actuator.dbc\"", "\"felbrake.dbc\"")
    }));
    assert!(
        e.contains("felbrake.dbc:73: the output BRAKE_CTRL_STATUS's identifier 0x230 is BRAKE_2's on bus pt (toyota_nodsu_pt_generated.dbc:128): felbrake would transmit on it"),
        "{e}"
    );
    // And on the radar's bus, its command on TRACK_B_0's 0x220.
    let e = error(toyota_edited(|t| {
        t.replace(
            "dbc = [\"toyota_adas.dbc\"]",
            "dbc = [\"toyota_adas.dbc\", \"felbrake.dbc\"]",
        )
        .replace("[output]\nbus = \"pt\"", "[output]\nbus = \"radar\"")
    }));
    assert!(
        e.contains("the output BRAKE_CMD's identifier 0x220 is TRACK_B_0's on bus radar"),
        "{e}"
    );
}

#[test]
fn two_inputs_on_one_identifier_are_refused() {
    let e = error(toyota_edited(|t| {
        t.replace(
            "# [brake_pressure]\n# bus = \"pt\"\n# message = \"BRAKE_MODULE\"\n# signal = \"BRAKE_PRESSURE\"\n# unit = \"raw\"\n# pa_per_unit = 20000",
            "[brake_pressure]\nbus = \"pt\"\nmessage = \"GAS_PEDAL\"\nsignal = \"GAS_PEDAL\"\nunit = \"raw\"\npa_per_unit = 20000",
        )
    }));
    assert!(
        e.contains(
            "two inputs on identifier 0x2C1 (GAS_PEDAL) of bus pt: brake_pressure and driver"
        ),
        "{e}"
    );
}

#[test]
fn a_dbc_that_does_not_parse_and_a_profile_that_is_not_toml_name_their_line() {
    let e = error(toyota_edited(|t| {
        t.replace("count = 16", "count = sixteen")
    }));
    let line = line_of(&toyota_text(), "count = 16");
    assert!(e.starts_with(&format!("car.toml:{line}: ")), "{e}");
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../profiles/toyota-rav4-2018");
    let adas = std::fs::read_to_string(dir.join("toyota_adas.dbc")).unwrap();
    let broken = adas.replacen(" SG_ LAT_DIST : 31|11@0-", " SG_ LAT_DIST : 31|11@0*", 1);
    let line = line_of(&broken, "31|11@0*");
    let e = match Vehicle::from_sources(Sources {
        profile_name: "car.toml".into(),
        profile: std::fs::read_to_string(dir.join("profile.toml")).unwrap(),
        dbcs: vec![
            (
                "toyota_nodsu_pt_generated.dbc".into(),
                std::fs::read_to_string(dir.join("toyota_nodsu_pt_generated.dbc")).unwrap(),
            ),
            (
                "felbrake_actuator.dbc".into(),
                std::fs::read_to_string(dir.join("felbrake_actuator.dbc")).unwrap(),
            ),
            ("toyota_adas.dbc".into(), broken),
        ],
    }) {
        Ok(_) => panic!("built"),
        Err(e) => e.to_string(),
    };
    assert!(e.starts_with(&format!("toyota_adas.dbc:{line}:")), "{e}");
}

#[test]
fn signals_too_narrow_for_the_configuration_are_named() {
    let v = Vehicle::felbrake();
    let mut r = Requirements {
        v_max_mps: 80.0 / 3.6,
        dist_max_m: 63.0,
        i_max_a: 2.0,
        period_ms: 100.0,
        accel_override_pct: 5.0,
    };
    assert!(v.check(&r).is_ok());
    r.v_max_mps = 100.0 / 3.6;
    r.i_max_a = 6.0;
    let e = v.check(&r).unwrap_err().to_string();
    assert!(
        e.contains("WHEEL_SPEEDS.WHEEL_SPEED_FL carries 0 to 22.75, too narrow for the speeds felbrake brakes from"),
        "{e}"
    );
    assert!(
        e.contains("BRAKE_CMD.SOLENOID_CURRENT carries 0 to 5, too narrow for 0 to i_max_a"),
        "{e}"
    );
    assert!(e.starts_with("felbrake (built in):"), "{e}");
}
