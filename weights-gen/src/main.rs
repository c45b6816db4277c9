//! `weights-gen`: convert and inspect MinkowskiEngine checkpoints.

fn main() -> std::process::ExitCode {
    eprintln!("weights-gen: no commands yet");
    std::process::ExitCode::FAILURE
}
