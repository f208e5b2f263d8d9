//! `rovctl sim`. (Being written.)

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> ExitCode {
    super::failure("rovctl sim: not implemented yet")
}
