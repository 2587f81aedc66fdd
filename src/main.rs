//! The `uwdt` binary: the program is the library's [`uwdt::run`].

fn main() -> std::process::ExitCode {
    std::process::ExitCode::from(uwdt::run(std::env::args_os()))
}
