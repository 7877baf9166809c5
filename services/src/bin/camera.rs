//! The `camera` service process (the `tracked` vision source); started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main("camera")
}
