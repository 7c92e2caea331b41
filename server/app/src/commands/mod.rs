pub mod board;
pub mod calibrate;
pub mod design;
pub mod detect;
pub mod devices;
pub mod estimate;
pub mod predict;
pub mod serve;
pub mod session;
pub mod sim;
pub mod sim_prototype;

/// `digsight` with no arguments: DESIGN.md's contract is to serve the simulated excavator on
/// http://127.0.0.1:8080.
pub fn serve_default() -> anyhow::Result<()> {
    // The defaults are `serve`'s own, so that the two can never differ.
    use clap::Parser as _;
    match crate::cli::Cli::parse_from(["digsight", "serve"]).command {
        Some(crate::cli::Command::Serve(args)) => serve::run(&args),
        _ => unreachable!("`digsight serve` parses as the serve command"),
    }
}
