//! Compiles the vendored protocol definitions (`proto/`) into Rust: dm_env_rpc (messages and
//! gRPC stubs, `src/remote/`), TensorBoard's `Event` / `Summary` (`src/run/tensorboard.rs`) and
//! ONNX's `ModelProto` (`src/run/onnx.rs`).
//!
//! Why protox: prost-build and tonic-build normally shell out to `protoc`, which a fresh machine
//! does not have; protox parses the `.proto` files in pure Rust into the same
//! `FileDescriptorSet`, so `cargo build` needs nothing but crates.io.
//!
//! It also obtains MuJoCo for the MuJoCo tasks (`src/env/mujoco/`): see [`mujoco`].

fn main() -> Result<(), Box<dyn std::error::Error>> {
    mujoco();
    let files = [
        "proto/dm_env_rpc/v1/dm_env_rpc.proto",
        "proto/tensorboard/compat/proto/event.proto",
        "proto/onnx/onnx.proto",
    ];
    println!("cargo:rerun-if-changed=proto");
    let fds = protox::compile(files, ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}

/// The MuJoCo version the binding is compiled against (its headers) and loads (its library).
const MUJOCO_VERSION: &str = "3.17.0";
/// The Gymnasium whose MJCF files the MuJoCo tasks load (`gymnasium/envs/mujoco/assets/`).
const GYMNASIUM_VERSION: &str = "1.4.0";

/// MuJoCo for the MuJoCo tasks: the library and headers from PyPI's `mujoco` wheel and the model
/// files from the `gymnasium` wheel, fetched once with pip into `<target>/mujoco-deps/` (or taken
/// from `ARA3C_MUJOCO_DIR`, a folder holding `libmujoco.so.3.17.0` and `include/mujoco/`, such as
/// an installed `mujoco` Python package, and `ARA3C_GYMNASIUM_ASSETS`). The field accessors
/// (`shim.c`) are compiled against those headers; the library itself is loaded at run time from
/// the path recorded here, so nothing needs `LD_LIBRARY_PATH`.
///
/// Why not `mujoco-rs`: its build script must find `libmujoco.so` (unversioned, which the wheel
/// does not ship) before any code of ours runs, so the build could not fetch the library itself,
/// and without the library nothing would build. Here, without network or library, everything
/// else builds and the MuJoCo tasks answer with one line that says what to do.
fn mujoco() {
    println!("cargo:rerun-if-changed=src/env/mujoco/shim.c");
    println!("cargo:rerun-if-env-changed=ARA3C_MUJOCO_DIR");
    println!("cargo:rerun-if-env-changed=ARA3C_GYMNASIUM_ASSETS");
    println!("cargo::rustc-check-cfg=cfg(ara3c_mujoco)");
    match locate_mujoco() {
        Ok((lib, include, assets)) => {
            cc::Build::new()
                .file("src/env/mujoco/shim.c")
                .include(&include)
                .warnings(false)
                .compile("ara3c_mujoco_shim");
            // Deleted later (target/mujoco-deps removed): fetched again on the next build.
            println!("cargo:rerun-if-changed={}", lib.display());
            println!("cargo:rerun-if-changed={}", assets.display());
            println!("cargo:rustc-cfg=ara3c_mujoco");
            println!("cargo:rustc-env=ARA3C_MUJOCO_LIB={}", lib.display());
            println!(
                "cargo:rustc-env=ARA3C_MUJOCO_ASSETS_DEFAULT={}",
                assets.display()
            );
            println!("cargo:rustc-env=ARA3C_MUJOCO_MISSING=");
        }
        Err(why) => {
            // A path that does not exist makes cargo run this script again on every build,
            // so the next build with PyPI reachable fetches MuJoCo (offline, pip gives up
            // quickly: --retries 2).
            if let Ok(target) = target_dir() {
                let marker = target.join("mujoco-deps").join("fetched");
                println!("cargo:rerun-if-changed={}", marker.display());
            }
            println!("cargo:warning=MuJoCo tasks disabled: {why}");
            println!("cargo:rustc-env=ARA3C_MUJOCO_MISSING={why}");
        }
    }
}

use std::path::{Path, PathBuf};

/// (library file, include folder, assets folder), fetched if needed.
fn locate_mujoco() -> Result<(PathBuf, PathBuf, PathBuf), String> {
    let lib_name = format!("libmujoco.so.{MUJOCO_VERSION}");
    let deps = target_dir()?.join("mujoco-deps");
    let (lib, include) = match std::env::var_os("ARA3C_MUJOCO_DIR") {
        Some(dir) => {
            let dir = PathBuf::from(dir);
            (dir.join(&lib_name), dir.join("include"))
        }
        None => {
            let dir = deps.join(format!("mujoco-{MUJOCO_VERSION}"));
            if !dir.join(&lib_name).is_file() {
                fetch_wheel(
                    "mujoco",
                    MUJOCO_VERSION,
                    &deps,
                    &dir,
                    &["mujoco/include/", "mujoco/libmujoco"],
                    "mujoco",
                )?;
            }
            (dir.join(&lib_name), dir.join("include"))
        }
    };
    if !lib.is_file() {
        return Err(format!("{} does not exist (ARA3C_MUJOCO_DIR must hold MuJoCo {MUJOCO_VERSION}'s {lib_name} and include/)", lib.display()));
    }
    if !include.join("mujoco").join("mujoco.h").is_file() {
        return Err(format!("{} holds no mujoco/mujoco.h", include.display()));
    }
    let assets = match std::env::var_os("ARA3C_GYMNASIUM_ASSETS") {
        Some(dir) => PathBuf::from(dir),
        None => {
            let dir = deps.join(format!("gymnasium-{GYMNASIUM_VERSION}"));
            if !dir.join("hopper.xml").is_file() {
                fetch_wheel(
                    "gymnasium",
                    GYMNASIUM_VERSION,
                    &deps,
                    &dir,
                    &["gymnasium/envs/mujoco/assets/"],
                    "gymnasium/envs/mujoco/assets",
                )?;
            }
            dir
        }
    };
    Ok((lib, include, assets))
}

/// `<target>` from this build's `OUT_DIR` (`<target>/<profile>/build/<crate>/out`), so that every
/// profile shares one download.
fn target_dir() -> Result<PathBuf, String> {
    let out = PathBuf::from(std::env::var_os("OUT_DIR").ok_or("OUT_DIR is not set")?);
    out.ancestors()
        .nth(4)
        .map(Path::to_path_buf)
        .ok_or_else(|| format!("no target folder above {}", out.display()))
}

/// Downloads `package==version`'s wheel with pip and extracts the members starting with one of
/// `prefixes` into `dest`, with `strip` taken off their paths. Into a temporary folder first,
/// renamed at the end, so an interrupted build never leaves half a library.
fn fetch_wheel(
    package: &str,
    version: &str,
    deps: &Path,
    dest: &Path,
    prefixes: &[&str],
    strip: &str,
) -> Result<(), String> {
    let python = std::env::var("ARA3C_PYTHON").unwrap_or_else(|_| "python3".into());
    let wheels = deps.join("wheels");
    std::fs::create_dir_all(&wheels)
        .map_err(|e| format!("cannot create {}: {e}", wheels.display()))?;
    let spec = format!("{package}=={version}");
    let out = std::process::Command::new(&python)
        .args(["-m", "pip", "download", "--disable-pip-version-check", "-q", "--no-deps", "--only-binary=:all:", "--retries", "2", "--timeout", "15", "-d"])
        .arg(&wheels)
        .arg(&spec)
        .output()
        .map_err(|e| format!("cannot run {python} -m pip to fetch {spec} ({e}); install Python 3 with pip, or set ARA3C_MUJOCO_DIR"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("")
            .trim();
        return Err(format!("`pip download {spec}` failed ({last}); connect to PyPI and rebuild, or set ARA3C_MUJOCO_DIR"));
    }
    let tmp = dest.with_extension("partial");
    let _ = std::fs::remove_dir_all(&tmp);
    let script = r#"
import sys, zipfile, glob, os
wheel = sorted(glob.glob(os.path.join(sys.argv[1], sys.argv[2] + '-' + sys.argv[3] + '-*.whl')))[-1]
strip = sys.argv[5]
with zipfile.ZipFile(wheel) as z:
    for n in z.namelist():
        if n.startswith(tuple(sys.argv[6:])) and not n.endswith('/'):
            out = os.path.join(sys.argv[4], os.path.relpath(n, strip))
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with open(out, 'wb') as f:
                f.write(z.read(n))
"#;
    let status = std::process::Command::new(&python)
        .args(["-c", script])
        .arg(&wheels)
        .arg(package)
        .arg(version)
        .arg(&tmp)
        .arg(strip)
        .args(prefixes)
        .output()
        .map_err(|e| format!("cannot run {python}: {e}"))?;
    if !status.status.success() {
        return Err(format!(
            "extracting the {spec} wheel failed: {}",
            String::from_utf8_lossy(&status.stderr).trim()
        ));
    }
    let _ = std::fs::remove_dir_all(dest);
    std::fs::rename(&tmp, dest)
        .map_err(|e| format!("cannot move {} into place: {e}", tmp.display()))
}
