//! Compiles the vendored dm_env_rpc protocol (`proto/`) into Rust.
//!
//! Why protox: prost-build and tonic-build normally shell out to `protoc`, which a fresh machine
//! does not have; protox parses the `.proto` files in pure Rust into the same
//! `FileDescriptorSet`, so `cargo build` needs nothing but crates.io.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files = ["proto/dm_env_rpc/v1/dm_env_rpc.proto"];
    for f in files.iter().chain(&["proto/google/rpc/status.proto"]) {
        println!("cargo:rerun-if-changed={f}");
    }
    let fds = protox::compile(files, ["proto"])?;
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_fds(fds)?;
    Ok(())
}
