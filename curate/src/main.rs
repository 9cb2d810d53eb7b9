//! The `curate` binary: everything is in the library's [`curate::entry`].

fn main() -> std::process::ExitCode {
    curate::entry()
}
