//! # teleop-msgs: the wire contract as Rust types
//!
//! Owns the Rust side of `proto/teleop/v1`: the prost types (module [`v1`]), the serialized
//! descriptor set ([`FILE_DESCRIPTOR_SET`], for MCAP recordings and reflection), and the
//! [`Stamped`] trait that the bus uses to stamp and check the common header.
//!
//! The `.proto` files are the source of truth; nothing here is written by hand but small
//! conversions to `nalgebra` types. This crate must never depend on the bus or on any service.

pub mod convert;

/// Generated prost types of package `teleop.v1`.
pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/teleop.v1.rs"));
}

/// Serialized `google.protobuf.FileDescriptorSet` of every file in `proto/teleop/v1`.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/teleop_v1_descriptor_set.bin"));

/// A message whose field 1 is the common [`v1::Header`]. Implemented (by the build script) for
/// exactly the messages of the contract that have one.
pub trait Stamped: prost::Message + Default + Clone + Send + Sync + 'static {
    /// Fully qualified protobuf name, e.g. `teleop.v1.ArmCommand`.
    const TYPE_NAME: &'static str;
    fn header(&self) -> Option<&v1::Header>;
    fn header_mut(&mut self) -> &mut v1::Header;
}

include!(concat!(env!("OUT_DIR"), "/stamped_impls.rs"));

/// Finger order of every per-finger array of the contract (index, middle, ring, thumb).
pub const FINGERS: [v1::Finger; 4] = [v1::Finger::Index, v1::Finger::Middle, v1::Finger::Ring, v1::Finger::Thumb];

impl v1::Finger {
    /// Position in per-finger arrays (index 0 … thumb 3); `None` for `Unspecified`.
    #[must_use]
    pub fn array_index(self) -> Option<usize> {
        FINGERS.iter().position(|f| *f == self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn every_message_with_a_header_is_stamped() {
        let set = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).expect("decodes");
        let mut with_header = Vec::new();
        for file in &set.file {
            for m in &file.message_type {
                if m.field.iter().any(|f| f.name() == "header") {
                    with_header.push(format!("teleop.v1.{}", m.name()));
                }
            }
        }
        with_header.sort();
        let mut stamped: Vec<String> = STAMPED_TYPE_NAMES.iter().map(|s| s.to_string()).collect();
        stamped.sort();
        assert_eq!(with_header, stamped, "a header must be field 1 of type Header");
        assert!(stamped.len() >= 18, "the contract covers the whole system");
    }

    #[test]
    fn header_accessors_round_trip() {
        let mut cmd = v1::ArmCommand::default();
        assert!(cmd.header().is_none());
        cmd.header_mut().seq = 7;
        let bytes = cmd.encode_to_vec();
        let back = v1::ArmCommand::decode(bytes.as_slice()).expect("decodes");
        assert_eq!(back.header().map(|h| h.seq), Some(7));
        assert_eq!(<v1::ArmCommand as Stamped>::TYPE_NAME, "teleop.v1.ArmCommand");
    }

    #[test]
    fn finger_indices() {
        assert_eq!(v1::Finger::Thumb.array_index(), Some(3));
        assert_eq!(v1::Finger::Unspecified.array_index(), None);
    }
}
