//! The Python package (`python/`, PyO3 + maturin): its abi3 wheel is built with maturin and
//! installed into the shared test venv (`tests/common/python.rs`), then
//! `tests/python/package_test.py` checks it against third-party references: Gymnasium's
//! `env_checker` and its own `Pendulum-v1` step for step, PettingZoo's `parallel_api_test`, the
//! `ara3c` command line (evaluate, attack, robustness and error messages must be the CLI's),
//! and a numpy forward pass written from docs/policy-format.md; plus training with a callback,
//! a clean stop by callback, exception and real SIGINT (checkpoint written, resumable); and
//! training on Gymnasium's own `Pendulum-v1` stepped in Python (`ara3c.train(env=...)`):
//! deterministic with one worker, its exceptions raised as themselves, Ctrl-C clean. Then
//! `tests/python/ray_test.py` runs `ara3c.ray` on a local 2-CPU Ray cluster against local runs.
//!
//! The wheel is built with the `py-test` profile into `target/py-test/` (the first build
//! compiles the library's dependencies once more; later ones are incremental).

use std::path::Path;
use std::process::Command;

mod common;

#[test]
fn python_package_builds_and_passes_its_checks() {
    let python = common::python::python();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    let wheels = tmp.join("wheels");
    let _ = std::fs::remove_dir_all(&wheels);
    let started = std::time::Instant::now();
    common::python::run(
        Command::new(&python)
            .args([
                "-m",
                "maturin",
                "build",
                "--quiet",
                "--profile",
                "py-test",
                "-m",
            ])
            .arg(root.join("python/Cargo.toml"))
            .arg("-o")
            .arg(&wheels)
            .arg("-i")
            .arg(&python)
            // The venv's own interpreter, whatever python3 the machine has.
            .env("PYO3_PYTHON", &python),
        "maturin build of the Python package",
    );
    let wheel = std::fs::read_dir(&wheels)
        .expect("the wheel folder")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .expect("maturin wrote a wheel");
    let name = wheel.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.contains("abi3"), "not an abi3 wheel: {name}");
    common::python::run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--disable-pip-version-check", "-q"])
            .args(["--force-reinstall", "--no-deps"])
            .arg(&wheel),
        "pip install of the wheel",
    );
    eprintln!(
        "wheel built and installed in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let work = tmp.join("python-package");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let out = Command::new(&python)
        .arg(root.join("tests/python/package_test.py"))
        .arg(env!("CARGO_BIN_EXE_ara3c"))
        .arg(&work)
        .output()
        .expect("run the package checks");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "the package checks failed:\n{text}");
    // Every check ran (a check skipped by mistake must not pass silently).
    let passed = text.lines().filter(|l| l.starts_with("ok check_")).count();
    assert_eq!(passed, 12, "{text}");
    eprintln!("{text}");

    // ara3c.ray on a local `ray.init(num_cpus=2)` cluster (tests/python/ray_test.py).
    let work = tmp.join("python-ray");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let started = std::time::Instant::now();
    let out = Command::new(&python)
        .arg(root.join("tests/python/ray_test.py"))
        .arg(env!("CARGO_BIN_EXE_ara3c"))
        .arg(&work)
        // A cluster of its own: never one that RAY_ADDRESS names.
        .env_remove("RAY_ADDRESS")
        .output()
        .expect("run the Ray checks");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "the Ray checks failed:\n{text}");
    let passed = text.lines().filter(|l| l.starts_with("ok check_")).count();
    assert_eq!(passed, 3, "{text}");
    eprintln!(
        "{text}Ray checks in {:.1} s",
        started.elapsed().as_secs_f64()
    );
}
