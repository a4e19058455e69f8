//! Helpers shared by the integration tests: run the binary, make scratch folders, read
//! numbers out of its reports.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, dead_code)]

use std::path::Path;
use std::process::Command;

/// The shared data folder (`../shared/data` beside the repository), or `None` with a
/// visible message when it is absent; under `CI=true` its absence fails the test.
pub fn data_dir() -> Option<std::path::PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data");
    if d.is_dir() {
        return Some(d);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "CI=true but the shared data folder {} is missing",
            d.display()
        );
    }
    eprintln!(
        "SKIPPED: {} not found (the real-data tests need ../shared/data)",
        d.display()
    );
    None
}

/// Whether the independent checker `tool` runs (`tool ARGS`, e.g. `--version`). Without
/// it a test skips with a message naming `package`; under `CI=true`, where `.ci/run`
/// installs it, its absence fails the test.
pub fn have_checker(tool: &str, args: &[&str], package: &str) -> bool {
    if Command::new(tool).args(args).output().is_ok() {
        return true;
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true but {tool} ({package}) is missing");
    }
    eprintln!("SKIPPED: {tool} ({package}) not installed");
    false
}

/// Runs `lislam` with `args`: (success, stdout, stderr).
pub fn lislam(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args(args)
        .output()
        .expect("run lislam");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A scratch folder for one test, removed when the test is done with it. A failed test
/// keeps it and names it on stderr, so what the run wrote can be looked at.
pub struct Scratch(Option<tempfile::TempDir>);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        self.0.as_ref().map(|d| d.path()).unwrap()
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        self
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Some(d) = self.0.take() {
            if std::thread::panicking() {
                eprintln!(
                    "kept the failed test's scratch folder {}",
                    d.keep().display()
                );
            }
        }
    }
}

/// A fresh scratch folder, named `lislam-it-NAME-...` under the system's temporary
/// folder (a leftover of another run is never reused).
pub fn temp_dir(name: &str) -> Scratch {
    let d = tempfile::Builder::new()
        .prefix(&format!("lislam-it-{name}-"))
        .tempdir()
        .unwrap();
    Scratch(Some(d))
}

/// The number just before the first `label` in `text` ("942 loop edges").
pub fn number_before(text: &str, label: &str) -> f64 {
    let i = text
        .find(label)
        .unwrap_or_else(|| panic!("{label:?} not in {text}"));
    text[..i]
        .split_ascii_whitespace()
        .last()
        .and_then(|t| t.trim_start_matches(['(', ';']).parse().ok())
        .unwrap_or_else(|| panic!("no number before {label:?} in {text}"))
}

/// The first number after `label` in `text`.
pub fn number_after(text: &str, label: &str) -> f64 {
    let i = text
        .find(label)
        .unwrap_or_else(|| panic!("{label:?} not in {text}"));
    text[i + label.len()..]
        .split_ascii_whitespace()
        .next()
        .and_then(|t| t.trim_end_matches([',', ';', ')']).parse().ok())
        .unwrap_or_else(|| panic!("no number after {label:?} in {text}"))
}

/// Starts `lislam sensor emulate` on a free port serving `log`; returns the child and
/// its address (`127.0.0.1:PORT`).
pub fn emulator(log: &std::path::Path, extra: &[&str]) -> (std::process::Child, String) {
    let mut args = vec!["--log", log.to_str().unwrap()];
    args.extend_from_slice(extra);
    emulator_with(&args)
}

/// Starts `lislam ARGS...` and returns it with the first line it printed.
fn spawn_printing(args: &[&str]) -> (std::process::Child, String) {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_lislam"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    (child, first)
}

/// Starts `lislam sensor emulate --tcp 127.0.0.1:0 ARGS...`; returns the child and its
/// address.
pub fn emulator_with(extra: &[&str]) -> (std::process::Child, String) {
    let mut args = vec!["sensor", "emulate", "--tcp", "127.0.0.1:0"];
    args.extend_from_slice(extra);
    let (child, first) = spawn_printing(&args);
    let addr = first
        .split_ascii_whitespace()
        .find(|t| t.starts_with("127.0.0.1:"))
        .unwrap_or_else(|| panic!("no address in {first:?}"))
        .to_string();
    (child, addr)
}

/// Starts `lislam sensor emulate --pty LINK ARGS...` (a USB unit on a pseudo-terminal
/// the emulator opens itself); returns the child once `link` leads to the device.
pub fn emulator_on_pty(link: &std::path::Path, extra: &[&str]) -> std::process::Child {
    let mut args = vec!["sensor", "emulate", "--pty", link.to_str().unwrap()];
    args.extend_from_slice(extra);
    let (child, first) = spawn_printing(&args);
    assert!(
        first.contains("/dev/pts/") && link.exists(),
        "no pseudo-terminal: {first:?}"
    );
    child
}
