//! One Python virtual environment for every test that checks ara3c against a reference Python
//! package (dm-env-rpc's compliance suite, Gymnasium, PettingZoo, onnxruntime, TensorBoard's
//! event reader, roslibpy, ...). It lives under `target/` and is reused while it has the
//! packages, so only the first run on a machine downloads them; one venv for all, so CI
//! downloads each package once. Without Python or PyPI the tests fail, loudly: a skipped check
//! against a reference must not look like a passed one.
//!
//! To add a package: append it (pinned) to [`PACKAGES`] and its import to [`IMPORTS`].

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// Every package the Python-side tests use, pinned so that a verdict is reproducible.
pub const PACKAGES: &[&str] = &[
    "dm-env-rpc==1.1.7",
    "numpy",
    "absl-py",
    "gymnasium==1.4.0",
    // Gymnasium's MuJoCo tasks, at the version the library links (tests/mujoco.rs); imageio is
    // what gymnasium.envs.mujoco imports for rendering.
    "mujoco==3.17.0",
    "imageio==2.38.2",
    "tensorboard==2.21.0",
    "onnx==1.23.2",
    "onnxruntime==1.31.1",
    "roslibpy==2.1.0",
    // The Python package's build and its PettingZoo check (tests/python_package.rs).
    "maturin==1.16.0",
    "pettingzoo==1.27.0",
    // ara3c.ray's checks on a local 2-CPU cluster (tests/python/ray_test.py): an 81 MB wheel,
    // +260 MB installed; its pip install took 131 s on the loaded 2-core dev machine.
    "ray==2.61.0",
];
/// One import per package above: the venv is complete when these all import.
pub const IMPORTS: &str = "import dm_env_rpc.v1.compliance, numpy, absl, grpc, gymnasium, \
    tensorboard.backend.event_processing.event_accumulator, onnx, onnxruntime, roslibpy, \
    maturin, pettingzoo, ray, mujoco, imageio";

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

/// Runs `cmd`, which must succeed; panics with its output otherwise.
pub fn run(cmd: &mut Command, what: &str) {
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

/// The shared venv's python, made (or completed) if needed. Tests of one binary make it one at
/// a time; cargo runs test binaries one after another, so two never race on it.
pub fn python() -> PathBuf {
    static MAKING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = MAKING.lock().unwrap_or_else(|p| p.into_inner());
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("py-venv");
    let python = venv_python(&dir);
    if has_packages(&python) {
        return python;
    }
    if !python.exists() {
        let base = std::env::var("ARA3C_PYTHON").unwrap_or_else(|_| "python3".into());
        let _ = std::fs::remove_dir_all(&dir);
        run(
            Command::new(&base).args(["-m", "venv"]).arg(&dir),
            "creating the Python venv (set ARA3C_PYTHON to a Python >= 3.9 with venv)",
        );
    }
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "-q"])
            .args(PACKAGES),
        "pip install of the reference Python packages (needs PyPI)",
    );
    assert!(has_packages(&python), "the venv lacks {IMPORTS}");
    python
}
