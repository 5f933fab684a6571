//! The `territory` binary.

use std::process::ExitCode;

use clap::{CommandFactory, Parser};
use territory::cli::{Cli, run};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Some(command) => run(command),
        None => Cli::command().print_help().map_err(Into::into),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The chain of causes on one line, without a backtrace: these are user errors.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
