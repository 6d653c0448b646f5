//! egovox.v1 wire format.
//!
//! The prost types generated from `proto/egovox/v1/*.proto`, the complete FileDescriptorSet those
//! files compile to (MCAP schemas embed it so Foxglove and the Python `mcap-protobuf-support`
//! decoder read every channel), and the table of which message type travels on which topic.
//! This crate only describes data: it never opens files or sockets.

/// Generated prost types of package `egovox.v1`.
pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/egovox.v1.rs"));
}

pub mod convert;
pub mod depth;
pub mod mesh;
pub mod retime;
pub mod taxonomy;
pub mod topics;
pub mod volume;

pub use prost::Message;

/// Encoded `google.protobuf.FileDescriptorSet` of every egovox.v1 file, dependencies included.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/egovox_v1_descriptor.bin"));

/// Protobuf package of every egovox message.
pub const PACKAGE: &str = "egovox.v1";

/// A prost message that has a fully qualified protobuf name, for schemas and encodings.
pub trait Named: prost::Message + Default + Clone + Send + Sync + 'static {
    /// Fully qualified protobuf name, e.g. `egovox.v1.CameraFrame`.
    const FULL_NAME: &'static str;
}

macro_rules! named {
    ($($ty:ident),* $(,)?) => {
        $(impl Named for v1::$ty {
            const FULL_NAME: &'static str = concat!("egovox.v1.", stringify!($ty));
        })*
        /// Fully qualified names of every top-level egovox message.
        pub const MESSAGE_NAMES: &[&str] = &[$(concat!("egovox.v1.", stringify!($ty))),*];
    };
}

named!(
    CameraFrame,
    PointObservations,
    DepthFrame,
    Boxes,
    Volume,
    Mesh,
    MeshUpdate,
    Metrics,
    NodeStatus,
    ReplayClock,
    Progress,
    ReplayCommand,
    ReplayState,
    SceneQuery,
    Visibility,
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptor_set_holds_every_message() {
        let fds = prost_types::FileDescriptorSet::decode(FILE_DESCRIPTOR_SET).expect("valid FDS");
        let mut names = Vec::new();
        for f in &fds.file {
            assert_eq!(f.package(), PACKAGE);
            for m in &f.message_type {
                names.push(format!("{}.{}", f.package(), m.name()));
            }
        }
        for n in MESSAGE_NAMES {
            assert!(
                names.iter().any(|x| x == n),
                "{n} missing from descriptor set"
            );
        }
        assert!(
            fds.file
                .iter()
                .any(|f| f.name() == "egovox/v1/common.proto")
        );
    }

    #[test]
    fn roundtrip_camera_frame() {
        let frame = v1::CameraFrame {
            header: Some(v1::Header {
                stamp_ns: 42,
                seq: 7,
                recording_id: "r".into(),
            }),
            stream: "rgb".into(),
            image: Some(v1::Image {
                encoding: v1::ImageEncoding::Mono8 as i32,
                width: 2,
                height: 1,
                data: vec![1, 2],
            }),
            ..Default::default()
        };
        let bytes = frame.encode_to_vec();
        let back = v1::CameraFrame::decode(bytes.as_slice()).unwrap();
        assert_eq!(back, frame);
    }
}
