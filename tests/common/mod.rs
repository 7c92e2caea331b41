//! What every end-to-end test of the binary needs.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the real `digsight` binary to completion.
pub fn digsight(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_digsight"))
        .args(args)
        .output()
        .expect("the binary starts")
}

pub fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The sample site of the prototype's layout B.
pub fn prototype_b_config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/prototype-b.toml")
}
