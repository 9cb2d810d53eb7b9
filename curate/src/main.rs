//! The `curate` binary: parse arguments, run, turn the outcome into an exit code.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = match curate::cli::Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // --help and --version are successes; every other parse error is a usage error (1).
            let code = if e.use_stderr() { 1 } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match curate::app::main(cli) {
        Ok(code) => ExitCode::from(code),
        Err(err) => {
            // Each cause once: most messages already carry their source's text.
            curate::say!("error: {}", curate::stages::error_chain(&err));
            ExitCode::from(err.exit_code())
        }
    }
}
