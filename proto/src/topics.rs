//! Topic table: the key suffixes (below the namespace) egovox uses and the message on each.
//!
//! Recordings store these suffixes as MCAP channel topics; the bus prefixes them with the
//! deployment namespace (default `egovox`).

/// Camera streams as named on the bus, in Aria order.
pub const CAMERA_STREAMS: [&str; 3] = ["rgb", "slam-left", "slam-right"];

/// Message type of a topic suffix, e.g. `sensor/rgb/frame` -> `egovox.v1.CameraFrame`.
pub fn message_type_for_topic(topic: &str) -> Option<&'static str> {
    let parts: Vec<&str> = topic.trim_matches('/').split('/').collect();
    Some(match parts.as_slice() {
        ["sensor", _, "frame"] => "egovox.v1.CameraFrame",
        ["sensor", "points"] => "egovox.v1.PointObservations",
        ["gt", "depth", _] => "egovox.v1.DepthFrame",
        ["gt", "obbs"] | ["pred", "obbs"] | ["scene", "obbs"] => "egovox.v1.Boxes",
        ["gt", "mesh"] | ["scene", "mesh"] => "egovox.v1.Mesh",
        ["scene", "mesh", "blocks"] => "egovox.v1.MeshUpdate",
        ["gt", "visible"] => "egovox.v1.Visibility",
        ["lifted"] | ["pred", "occupancy"] => "egovox.v1.Volume",
        ["eval", "metrics"] => "egovox.v1.Metrics",
        ["stats", _] => "egovox.v1.NodeStatus",
        ["progress", _] => "egovox.v1.Progress",
        ["replay", "clock"] | ["replay", "clock", _] => "egovox.v1.ReplayClock",
        _ => return None,
    })
}

/// Key suffix of a camera stream's frames.
pub fn camera_frame_topic(stream: &str) -> String {
    format!("sensor/{stream}/frame")
}

/// Key suffix of a stream's ground-truth depth.
pub fn gt_depth_topic(stream: &str) -> String {
    format!("gt/depth/{stream}")
}

pub const POINTS: &str = "sensor/points";
pub const GT_OBBS: &str = "gt/obbs";
pub const GT_MESH: &str = "gt/mesh";
pub const GT_VISIBLE: &str = "gt/visible";
pub const LIFTED: &str = "lifted";
pub const PRED_OBBS: &str = "pred/obbs";
pub const PRED_OCCUPANCY: &str = "pred/occupancy";
pub const SCENE_OBBS: &str = "scene/obbs";
pub const SCENE_MESH: &str = "scene/mesh";
/// Changed blocks of the fused surface (`egovox.v1.MeshUpdate`), what viewers follow.
pub const SCENE_MESH_BLOCKS: &str = "scene/mesh/blocks";
pub const EVAL_METRICS: &str = "eval/metrics";
pub const REPLAY_CLOCK: &str = "replay/clock";
pub const CONTROL_REPLAY: &str = "control/replay";

/// Key suffix of the replay clock a node relays to the nodes downstream of it (a tick goes out
/// once every input before it is processed and its outputs are published).
pub fn relayed_clock_topic(node: &str) -> String {
    format!("{REPLAY_CLOCK}/{node}")
}

/// Key suffix of a node's progress marks.
pub fn progress_topic(node: &str) -> String {
    format!("progress/{node}")
}

/// Key suffix of a node's statistics.
pub fn stats_topic(node: &str) -> String {
    format!("stats/{node}")
}

/// Key suffix of a node's liveliness token.
pub fn health_topic(node: &str) -> String {
    format!("health/{node}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_topics_have_types() {
        assert_eq!(
            message_type_for_topic("sensor/rgb/frame"),
            Some("egovox.v1.CameraFrame")
        );
        assert_eq!(
            message_type_for_topic("/gt/depth/slam-left"),
            Some("egovox.v1.DepthFrame")
        );
        assert_eq!(message_type_for_topic("scene/mesh"), Some("egovox.v1.Mesh"));
        assert_eq!(
            message_type_for_topic("scene/mesh/blocks"),
            Some("egovox.v1.MeshUpdate")
        );
        assert_eq!(
            message_type_for_topic("stats/recorder"),
            Some("egovox.v1.NodeStatus")
        );
        assert_eq!(message_type_for_topic("nope"), None);
    }
}
