//! The `ftc_control` service process; started by `runtime launch`.
fn main() -> std::process::ExitCode {
    hoverguard_services::process::main(
        "ftc_control",
        2,
        hoverguard_services::process::ftc_control::run,
    )
}
