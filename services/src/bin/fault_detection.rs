//! The `fault_detection` service process; started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("fault_detection")
}
