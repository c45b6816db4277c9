//! `trav`: traversability of LiDAR scans from the command line.

fn main() -> std::process::ExitCode {
    trav_host::cli::main()
}
