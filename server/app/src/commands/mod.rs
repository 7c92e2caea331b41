pub mod board;
pub mod calibrate;
pub mod design;
pub mod detect;
pub mod estimate;
pub mod predict;

/// `digsight` with no arguments: DESIGN.md's contract is to serve the simulated excavator on
/// http://127.0.0.1:8080. The server does not exist yet, and saying so beats pretending.
pub fn serve_default() -> anyhow::Result<()> {
    anyhow::bail!(
        "the onboard server (`digsight serve`, the default with no arguments) is not built yet; \
         available now: `digsight detect`, `estimate`, `predict`, `board` and `calibrate`. See `digsight --help`."
    )
}
