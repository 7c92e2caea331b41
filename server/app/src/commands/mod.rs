pub mod board;
pub mod calibrate;
pub mod design;
pub mod detect;
pub mod estimate;
pub mod predict;
pub mod serve;
pub mod session;

/// `digsight` with no arguments: DESIGN.md's contract is to serve the simulated excavator on
/// http://127.0.0.1:8080.
pub fn serve_default() -> anyhow::Result<()> {
    serve::run(&crate::cli::ServeArgs {
        config: None,
        source: "sim".into(),
        bind: std::net::SocketAddr::from(([127, 0, 0, 1], 8080)),
        web: None,
        potentiometer: None,
        pairing_tolerance: 0.1,
        sessions: "sessions".into(),
        no_record: false,
    })
}
