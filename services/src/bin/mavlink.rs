//! The `mavlink` service process (`mavlink.enabled`); started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("mavlink")
}
