//! The weights felbrake ships are the ones the documented command makes:
//! the simulation is deterministic, so regenerating them gives the same
//! file, byte for byte.

#[test]
fn the_shipped_weights_are_what_felbrake_experiment_weights_makes() {
    let w = felbrake_lab::experiment::shipped_weights().expect("the paper's step 1");
    assert!(
        w.to_json() + "\n" == felbrake::weights::SHIPPED_JSON,
        "daemon/weights/shipped.json is stale: regenerate it with \
         `felbrake-lab experiment weights --out daemon/weights/shipped.json`"
    );
}
