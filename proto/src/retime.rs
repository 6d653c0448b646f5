//! Shifting the times a message carries, for a replay that loops: on every pass after the first
//! the replayer moves each message's capture times forward by the passes so far, so the nodes see
//! one stream whose time keeps increasing (they reject time going backwards).

use prost::Message;

use crate::v1;

/// Adds `offset_ns` to every absolute time in `payload`, a message of type `message_type`
/// (the header's capture time, and a snippet window where one is set; 0,0 means none).
/// Returns `Ok(None)` for a type that is not an egovox.v1 message with times (passed on as it
/// is), and the decode error for a payload that is not the type it claims to be.
pub fn shift_times(
    message_type: &str,
    payload: &[u8],
    offset_ns: i64,
) -> Result<Option<Vec<u8>>, prost::DecodeError> {
    fn header(h: &mut Option<v1::Header>, offset_ns: i64) {
        if let Some(h) = h {
            h.stamp_ns = h.stamp_ns.saturating_add(offset_ns);
        }
    }
    fn window(start: &mut i64, end: &mut i64, offset_ns: i64) {
        if (*start, *end) != (0, 0) {
            *start = start.saturating_add(offset_ns);
            *end = end.saturating_add(offset_ns);
        }
    }
    macro_rules! with_header {
        ($ty:ty) => {{
            let mut m = <$ty>::decode(payload)?;
            header(&mut m.header, offset_ns);
            m.encode_to_vec()
        }};
    }
    let out = match message_type {
        "egovox.v1.CameraFrame" => with_header!(v1::CameraFrame),
        "egovox.v1.PointObservations" => with_header!(v1::PointObservations),
        "egovox.v1.DepthFrame" => with_header!(v1::DepthFrame),
        "egovox.v1.Mesh" => with_header!(v1::Mesh),
        "egovox.v1.Metrics" => with_header!(v1::Metrics),
        "egovox.v1.Boxes" => {
            let mut m = v1::Boxes::decode(payload)?;
            header(&mut m.header, offset_ns);
            window(&mut m.window_start_ns, &mut m.window_end_ns, offset_ns);
            m.encode_to_vec()
        }
        "egovox.v1.Volume" => {
            let mut m = v1::Volume::decode(payload)?;
            header(&mut m.header, offset_ns);
            window(&mut m.window_start_ns, &mut m.window_end_ns, offset_ns);
            m.encode_to_vec()
        }
        _ => return Ok(None),
    };
    Ok(Some(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stamped(ns: i64) -> Option<v1::Header> {
        Some(v1::Header {
            stamp_ns: ns,
            seq: 7,
            recording_id: "r".into(),
        })
    }

    #[test]
    fn moves_capture_times_and_set_windows_only() {
        let frame = v1::CameraFrame {
            header: stamped(1_000),
            stream: "rgb".into(),
            exposure_ns: 5_000,
            ..Default::default()
        };
        let out = shift_times("egovox.v1.CameraFrame", &frame.encode_to_vec(), 60)
            .unwrap()
            .unwrap();
        let back = v1::CameraFrame::decode(out.as_slice()).unwrap();
        assert_eq!(back.header.as_ref().unwrap().stamp_ns, 1_060);
        // Everything else as it was: sequence, recording, stream, the exposure (a duration).
        assert_eq!(
            back,
            v1::CameraFrame {
                header: Some(v1::Header {
                    stamp_ns: 1_060,
                    ..frame.header.clone().unwrap()
                }),
                ..frame
            }
        );

        let gt = v1::Boxes {
            header: stamped(10),
            ..Default::default()
        };
        let out = shift_times("egovox.v1.Boxes", &gt.encode_to_vec(), 5)
            .unwrap()
            .unwrap();
        let back = v1::Boxes::decode(out.as_slice()).unwrap();
        // GT boxes carry no window (0,0): it stays unset.
        assert_eq!(
            (
                back.header.unwrap().stamp_ns,
                back.window_start_ns,
                back.window_end_ns
            ),
            (15, 0, 0)
        );
        let pred = v1::Volume {
            header: stamped(10),
            window_start_ns: 1,
            window_end_ns: 9,
            ..Default::default()
        };
        let out = shift_times("egovox.v1.Volume", &pred.encode_to_vec(), 5)
            .unwrap()
            .unwrap();
        let back = v1::Volume::decode(out.as_slice()).unwrap();
        assert_eq!((back.window_start_ns, back.window_end_ns), (6, 14));
    }

    #[test]
    fn foreign_types_pass_and_garbage_is_an_error() {
        assert_eq!(
            shift_times("foxglove.SceneUpdate", b"\x01\x02", 5),
            Ok(None)
        );
        assert!(shift_times("egovox.v1.CameraFrame", b"\xff\xff\xff", 5).is_err());
    }
}
