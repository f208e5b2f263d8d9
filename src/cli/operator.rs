//! Operator tools: `rovctl goto`, `rovctl hold`, `rovctl release`. (Being written.)

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct GotoArgs {}
#[derive(clap::Args)]
pub struct ConnectArgs {}

pub fn goto(_args: GotoArgs) -> ExitCode {
    super::failure("rovctl goto: not implemented yet")
}
pub fn hold(_args: ConnectArgs) -> ExitCode {
    super::failure("rovctl hold: not implemented yet")
}
pub fn release(_args: ConnectArgs) -> ExitCode {
    super::failure("rovctl release: not implemented yet")
}
