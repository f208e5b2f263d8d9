//! Subcommand entry points. Each resolves its flags into validated config, then calls library code.
//! Exit codes: 0 success, 1 runtime failure, 2 bad input (flag, config file, stdin line).

pub mod bench;
pub mod daemon;
pub mod demo;
pub mod identify;
pub mod model;
pub mod operator;
pub mod sim;

use std::process::ExitCode;

/// Exit code for bad input: a flag, a config field or an input line out of range.
pub const EXIT_BAD_INPUT: u8 = 2;

/// Logs to stderr; `RUST_LOG` overrides `--log`.
pub fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(filter));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .init();
}

/// Prints a bad-input error (naming the field and the allowed range) and returns exit code 2. The
/// alternate form prints an error's whole chain ("--plant-actuation: thrusters[3].effectiveness: ..."),
/// not only its outermost context.
pub fn bad_input(err: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {err:#}");
    ExitCode::from(EXIT_BAD_INPUT)
}

/// Prints a runtime failure and returns exit code 1.
pub fn failure(err: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {err:#}");
    ExitCode::FAILURE
}
