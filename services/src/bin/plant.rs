//! The `plant` service process; started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("plant", 1, hoverguard_services::process::plant::run)
}
