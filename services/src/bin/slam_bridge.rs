//! The `slam_bridge` service process; started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("slam_bridge")
}
