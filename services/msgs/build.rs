//! Compiles `proto/teleop/v1/*.proto` with protox (a pure-Rust protobuf compiler, so no `protoc`
//! is needed) and generates the prost types, the serialized descriptor set (for recorders and
//! reflection), and the `Stamped` impls of every message whose field 1 is the common `Header`.

use std::{env, fmt::Write as _, fs, path::PathBuf};

use prost::Message as _;

const HEADER_TYPE: &str = ".teleop.v1.Header";

fn main() {
    let manifest_dir = PathBuf::from(env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let proto_root = manifest_dir.join("../../proto");
    let package_dir = proto_root.join("teleop/v1");
    println!("cargo:rerun-if-changed={}", package_dir.display());

    let mut files: Vec<PathBuf> = fs::read_dir(&package_dir)
        .expect("proto/teleop/v1 exists")
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| path.extension().is_some_and(|ext| ext == "proto"))
        .collect();
    files.sort();
    for file in &files {
        println!("cargo:rerun-if-changed={}", file.display());
    }

    let descriptor_set = match protox::compile(&files, [&proto_root]) {
        Ok(set) => set,
        Err(err) => panic!("the wire contract does not compile: {err:?}"),
    };

    let out_dir = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::write(out_dir.join("teleop_v1_descriptor_set.bin"), descriptor_set.encode_to_vec())
        .expect("write descriptor set");
    fs::write(out_dir.join("stamped_impls.rs"), stamped_impls(&descriptor_set)).expect("write impls");

    prost_build::Config::new().out_dir(&out_dir).compile_fds(descriptor_set).expect("generate prost types");
}

/// One `impl Stamped` per top-level message of package teleop.v1 whose field number 1 is
/// `Header header`: the bus stamps and checks exactly those, so the list can never drift.
fn stamped_impls(set: &prost_types::FileDescriptorSet) -> String {
    let mut out = String::new();
    let mut names = Vec::new();
    for file in &set.file {
        if file.package() != "teleop.v1" {
            continue;
        }
        for message in &file.message_type {
            let has_header =
                message.field.iter().any(|f| f.number() == 1 && f.name() == "header" && f.type_name() == HEADER_TYPE);
            if !has_header {
                continue;
            }
            let name = message.name();
            writeln!(
                out,
                "impl crate::Stamped for crate::v1::{name} {{\n    \
                 const TYPE_NAME: &'static str = \"teleop.v1.{name}\";\n    \
                 fn header(&self) -> Option<&crate::v1::Header> {{ self.header.as_ref() }}\n    \
                 fn header_mut(&mut self) -> &mut crate::v1::Header {{ self.header.get_or_insert_with(Default::default) }}\n}}"
            )
            .expect("write to string");
            names.push(format!("\"teleop.v1.{name}\""));
        }
    }
    writeln!(
        out,
        "/// Full names of every message type that carries the common header.\n\
         pub const STAMPED_TYPE_NAMES: &[&str] = &[{}];",
        names.join(", ")
    )
    .expect("write to string");
    out
}
