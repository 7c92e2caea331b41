//! The `digsight` binary: the command line, the live pipeline and the onboard server.

mod background;
mod board_layout;
mod calibration_files;
mod cli;
mod commands;
mod estimation;
mod frames;
mod guidance_pipeline;
mod layout;
mod pipeline;
mod potentiometer;
mod recorder;
mod server;
mod shared_fix;
mod sim;
mod site;
mod site_calibration;
mod studies;
mod survey;
mod v4l_source;
mod visualiser;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    let result = match cli.command {
        Some(cli::Command::Detect(args)) => commands::detect::run(&args),
        Some(cli::Command::Estimate(args)) => commands::estimate::run(&args),
        Some(cli::Command::Predict(args)) => commands::predict::run(&args),
        Some(cli::Command::Board(args)) => commands::board::run(&args),
        Some(cli::Command::Calibrate(args)) => commands::calibrate::run(&args),
        Some(cli::Command::Design(args)) => commands::design::run(&args),
        Some(cli::Command::Serve(args)) => commands::serve::run(&args),
        Some(cli::Command::Session(args)) => commands::session::run(&args),
        Some(cli::Command::Sim(args)) => commands::sim::run(&args),
        Some(cli::Command::Devices(args)) => commands::devices::run(&args),
        None => commands::serve_default(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}
