//! `don`: thin: parse the command line, call the library, map errors to
//! exit codes. Stages run in `don-worker` processes.

fn main() {
    let code =
        don::cli::main(don::stages::registry(), don::cli::WorkerCommand::beside_current_exe());
    std::process::exit(code);
}
