//! The reference implementation's verdict: DeepMind's `dm-env-rpc` Python package runs its own
//! compliance suite (`dm_env_rpc.v1.compliance`: Step, Reset, ResetWorld, CreateDestroyWorld,
//! JoinLeaveWorld) and a dm_env client episode against `ara3c serve`.
//!
//! The test makes its own virtual environment under `target/` and reuses it while it has the
//! packages, so only the first run downloads. Without Python or PyPI it fails, loudly: a
//! skipped compliance check must not look like a passed one.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The packages the suite needs (pinned, so that the verdict is reproducible).
const PACKAGES: &[&str] = &["dm-env-rpc==1.1.7", "numpy", "absl-py"];
const IMPORTS: &str = "import dm_env_rpc.v1.compliance, numpy, absl, grpc";

fn venv_python(dir: &Path) -> PathBuf {
    if cfg!(windows) {
        dir.join("Scripts").join("python.exe")
    } else {
        dir.join("bin").join("python")
    }
}

fn has_packages(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", IMPORTS])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn run(cmd: &mut Command, what: &str) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({cmd:?}):\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The venv's python, made (or repaired) if needed.
fn python_with_dm_env_rpc() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dm-env-rpc-venv");
    let python = venv_python(&dir);
    if has_packages(&python) {
        return python;
    }
    let base = std::env::var("ARA3C_PYTHON").unwrap_or_else(|_| "python3".into());
    let _ = std::fs::remove_dir_all(&dir);
    run(
        Command::new(&base).args(["-m", "venv"]).arg(&dir),
        "creating the Python venv (set ARA3C_PYTHON to a Python >= 3.9 with venv)",
    );
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "-q"])
            .args(PACKAGES),
        "pip install of the dm_env_rpc reference package (needs PyPI)",
    );
    assert!(has_packages(&python), "the venv lacks {IMPORTS}");
    python
}

#[test]
fn the_reference_compliance_suite_passes_against_ara3c_serve() {
    let python = python_with_dm_env_rpc();
    let mut server = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["serve", "--env", "pendulum-v1", "--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start ara3c serve");
    let mut line = String::new();
    BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line.split_whitespace().nth(2).unwrap_or("").to_string();
    assert!(addr.starts_with("127.0.0.1:"), "no address in {line:?}");
    let suite = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/compliance_test.py");
    let out = Command::new(&python)
        .arg(&suite)
        .env("ARA3C_SERVER", &addr)
        .output()
        .expect("run the compliance suite");
    server.kill().ok();
    server.wait().ok();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "compliance suite failed:\n{text}");
    // absltest prints "Ran N tests"; the five suites hold well over 40.
    let ran: usize = text
        .lines()
        .find_map(|l| l.strip_prefix("Ran ")?.split_whitespace().next()?.parse().ok())
        .unwrap_or(0);
    assert!(ran >= 40, "only {ran} compliance tests ran:\n{text}");
    eprintln!("{}", text.lines().rev().take(4).collect::<Vec<_>>().join(" | "));
}
