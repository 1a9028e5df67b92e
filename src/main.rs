//! The `mpclab` binary: argument parsing and dispatch only.

mod cli;

use std::io::Write as _;
use std::process::ExitCode;

use clap::Parser;

use mpclab::Error;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    let result = match &args.command {
        Some(cli::Command::Control(c)) => cli::control(c),
        Some(cli::Command::Bench(b)) => cli::bench(b),
        Some(cli::Command::Reproduce(r)) => cli::reproduce(r),
        Some(cli::Command::Sweep(s)) => cli::sweep(s),
        Some(cli::Command::Merge(m)) => cli::merge(m),
        None => cli::dashboard(&args.tui),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // Not eprintln!: with the terminal gone (a dashboard whose window
            // closed) stderr fails, and the exit status must still say why.
            let _ = writeln!(std::io::stderr(), "mpclab: error: {e}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 for bad input (usage), 1 for everything else.
fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Invalid { .. } | Error::Unknown { .. } | Error::Plant(_) => 2,
        _ => 1,
    }
}
