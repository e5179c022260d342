//! Generates the gRPC code from `proto/crownsmith/v1/crownsmith.proto` (the API's single source)
//! with a vendored `protoc`, so a fresh machine needs only cargo.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let proto = root.join("crownsmith/v1/crownsmith.proto");
    println!("cargo:rerun-if-changed={}", proto.display());
    if std::env::var_os("PROTOC").is_none() {
        // SAFETY of intent: build scripts are single-threaded; this only affects protoc lookup.
        unsafe { std::env::set_var("PROTOC", protoc_bin_vendored::protoc_bin_path()?) };
    }
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("crownsmith_descriptor.bin"))
        .compile_protos(&[proto], &[root])?;
    Ok(())
}
