//! The `ftc_control` service process; started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("ftc_control")
}
