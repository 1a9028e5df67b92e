//! The `mpclab` binary: argument parsing and dispatch only.

mod cli;

use std::process::ExitCode;

use clap::{CommandFactory, Parser};

use mpclab::Error;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    let result = match &args.command {
        Some(cli::Command::Control(c)) => cli::control(c),
        None => {
            // The live dashboard (issue 4) is not built yet; say so plainly.
            eprintln!(
                "mpclab: the live dashboard is not available in this build yet.\n\
                 Use a subcommand, e.g. `mpclab control --plant sine --sigma 0.2 --controller spline --x=-1`.\n"
            );
            let _ = cli::Cli::command().print_help();
            return ExitCode::from(2);
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mpclab: error: {e}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 for bad input (usage), 1 for everything else.
fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Invalid { .. } | Error::Unknown { .. } => 2,
        _ => 1,
    }
}
