//! The `ara3c` command line: parses arguments and calls the library. No logic lives here.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    match cli::run() {
        Ok(code) => code,
        Err(err)
            if err
                .downcast_ref::<ara3c::interrupt::Interrupted>()
                .is_some() =>
        {
            eprintln!("{err:#}");
            ExitCode::from(130)
        }
        Err(err) => {
            // One line that names the problem, never a backtrace: `{:#}` joins anyhow's context
            // chain with ": ".
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
