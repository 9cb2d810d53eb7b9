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
            let err = anyhow::Error::from(err);
            curate::say!("error: {err:#}");
            let code =
                err.downcast_ref::<curate::app::AppError>().map(|e| e.exit_code()).unwrap_or(2);
            ExitCode::from(code)
        }
    }
}
