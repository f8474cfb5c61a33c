//! Helpers shared by the integration tests (a `mod common;` in each file that uses them).

use std::process::Command;

/// Run the installed `cuticle` binary with `args`: exit code (−1 when killed by a signal),
/// stdout and stderr.
pub fn cuticle(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(args)
        .output()
        .expect("the cuticle binary runs");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}
