//! felbrake computes the same bits on every x86-64 CPU, so that a log
//! recorded on the car replays byte for byte on any machine: it imports
//! none of the C library's math routines that dispatch on the CPU's
//! features. glibc's exp, log, pow and the trigonometric functions pick an
//! FMA variant where the CPU has one; a log recorded in the test VM (no
//! FMA) diverged in the last bit of the feedforward at cycle 100 when
//! replayed on a host with FMA, and matched once glibc was told not to use
//! it (`GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use object::{Object, ObjectSymbol};

/// libm's routines with CPU-dispatched variants in glibc (x86-64), and
/// their relatives that could be added as freely.
const DISPATCHED: &[&str] = &[
    "exp", "exp2", "exp10", "expm1", "log", "log2", "log10", "log1p", "pow", "sin", "cos",
    "sincos", "tan", "atan", "atan2", "asin", "acos", "sinh", "cosh", "tanh", "cbrt", "hypot",
    "fma", "erf", "erfc", "lgamma", "tgamma",
];

#[test]
fn felbrake_imports_no_cpu_dispatched_math_routine() {
    let bin = std::fs::read(env!("CARGO_BIN_EXE_felbrake")).unwrap();
    let elf = object::File::parse(&*bin).unwrap();
    let imported: Vec<String> = elf
        .dynamic_symbols()
        .filter(|s| s.is_undefined())
        .filter_map(|s| s.name().ok().map(str::to_owned))
        .collect();
    assert!(
        imported.iter().any(|n| n == "clock_nanosleep"),
        "the symbol table was read: {imported:?}"
    );
    let found: Vec<&String> = imported
        .iter()
        .filter(|n| {
            // `exp`, `expf`, `exp@GLIBC_2.29`; and `erf` is not `er` + f.
            let base = n.split('@').next().unwrap_or(n);
            DISPATCHED.contains(&base)
                || base
                    .strip_suffix('f')
                    .is_some_and(|b| DISPATCHED.contains(&b))
        })
        .collect();
    assert!(
        found.is_empty(),
        "felbrake imports CPU-dispatched math routines: {found:?}"
    );
}
