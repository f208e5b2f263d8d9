//! `rovctl run`, `rovctl neutral`, `rovctl check-config`. (Being written.)

use std::process::ExitCode;

#[derive(clap::Args)]
pub struct RunArgs {}
#[derive(clap::Args)]
pub struct NeutralArgs {}
#[derive(clap::Args)]
pub struct CheckConfigArgs {}

pub fn run(_args: RunArgs) -> ExitCode {
    super::failure("rovctl run: not implemented yet")
}
pub fn neutral(_args: NeutralArgs) -> ExitCode {
    super::failure("rovctl neutral: not implemented yet")
}
pub fn check_config(_args: CheckConfigArgs) -> ExitCode {
    super::failure("rovctl check-config: not implemented yet")
}
