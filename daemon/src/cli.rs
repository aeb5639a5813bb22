//! What both command lines share (`felbrake` and `felbrake-lab`, which
//! includes this file): tracing set up for a terminal or journald, and
//! errors for users. In the binaries, not the library, because it speaks
//! anyhow.

use anyhow::Result;

/// Sets up tracing: to journald when started by systemd (JOURNAL_STREAM is
/// set), to the terminal otherwise; RUST_LOG filters (`level` or
/// `target=level` directives, comma-separated, as env_logger reads them),
/// `default_level` when it is unset or does not parse.
///
/// A `Targets` filter rather than `EnvFilter`: the latter's span and field
/// matching brings a regex engine, about 0.75 MB of text and read-only
/// data that mlockall holds resident in the car's program for nothing it
/// logs.
pub fn init_tracing(default_level: &str) {
    use tracing_subscriber::filter::{LevelFilter, Targets};
    use tracing_subscriber::prelude::*;
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|s| s.parse::<Targets>().ok())
        .unwrap_or_else(|| {
            Targets::new().with_default(default_level.parse().unwrap_or(LevelFilter::INFO))
        });
    if std::env::var_os("JOURNAL_STREAM").is_some()
        && let Ok(j) = tracing_journald::layer()
    {
        tracing_subscriber::registry().with(filter).with(j).init();
        return;
    }
    tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
                .with_target(false),
        )
        .init();
}

/// A closed pipe (`felbrake-lab pattern | head`) ends the output, not the program
/// with an error.
pub fn quiet_broken_pipe(r: Result<()>) -> Result<()> {
    match r {
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            Ok(())
        }
        other => other,
    }
}

/// Longest error line printed, bytes: a configuration value of megabytes
/// is named, not repeated.
const ERROR_LINE_MAX: usize = 2000;

/// The error for a user: one line, each cause once, at most
/// `ERROR_LINE_MAX` bytes; its backtrace only with FELBRAKE_BACKTRACE set
/// (captured when RUST_BACKTRACE or RUST_LIB_BACKTRACE is set too), since
/// a user's mistake is not a bug.
pub fn report_error(e: &anyhow::Error) {
    let line = format!("{e:#}");
    if line.len() > ERROR_LINE_MAX {
        let mut end = ERROR_LINE_MAX;
        while !line.is_char_boundary(end) {
            end -= 1;
        }
        eprintln!(
            "Error: {}... ({} bytes more)",
            &line[..end],
            line.len() - end
        );
    } else {
        eprintln!("Error: {line}");
    }
    if std::env::var_os("FELBRAKE_BACKTRACE").is_some() {
        eprintln!("{}", e.backtrace());
    }
}

/// The exit code of a command, its error reported as [`report_error`] does.
pub fn exit_code(r: Result<()>) -> std::process::ExitCode {
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            report_error(&e);
            std::process::ExitCode::FAILURE
        }
    }
}
