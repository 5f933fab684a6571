//! The `territory` binary.

use std::process::ExitCode;

use clap::Parser;
use territory::cli::{Cli, Command, run};

// mimalloc: the live sessions allocate and free small buffers on every worker thread at once
// (frames, messages); glibc's arenas spent a tenth of the server's CPU in their locks there.
#[global_allocator]
static ALLOC: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // With no subcommand, serve with the defaults (and their environment fallbacks).
    let result = run(cli
        .command
        .unwrap_or_else(|| Command::Serve(Box::new(Cli::serve_defaults()))));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The chain of causes on one line, without a backtrace: these are user errors.
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
