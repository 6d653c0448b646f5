//! The camera streams of an Aria device, by the names egovox uses on the wire and in configs
//! (`rgb`, `slam-left`, `slam-right`) and by their Aria labels (`camera-rgb`, ...).

use serde::{Deserialize, Serialize};

/// A camera stream of an Aria device. Serialised as its [`Stream::name`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Stream {
    /// `camera-rgb`: colour, 3 channels.
    #[serde(rename = "rgb")]
    Rgb,
    /// `camera-slam-left`: grey; the device frame.
    #[serde(rename = "slam-left")]
    SlamLeft,
    /// `camera-slam-right`: grey.
    #[serde(rename = "slam-right")]
    SlamRight,
}

impl Stream {
    /// All streams in Aria order (the order of [`Stream::index`]).
    pub const ALL: [Stream; 3] = [Stream::Rgb, Stream::SlamLeft, Stream::SlamRight];

    /// The name egovox uses in topics and configs: `rgb`, `slam-left`, `slam-right`.
    pub fn name(self) -> &'static str {
        match self {
            Stream::Rgb => "rgb",
            Stream::SlamLeft => "slam-left",
            Stream::SlamRight => "slam-right",
        }
    }

    /// The Aria label: `camera-rgb`, `camera-slam-left`, `camera-slam-right`.
    pub fn label(self) -> &'static str {
        match self {
            Stream::Rgb => "camera-rgb",
            Stream::SlamLeft => "camera-slam-left",
            Stream::SlamRight => "camera-slam-right",
        }
    }

    /// Image channels: 3 for RGB, 1 for the grey SLAM cameras.
    pub fn channels(self) -> usize {
        match self {
            Stream::Rgb => 3,
            Stream::SlamLeft | Stream::SlamRight => 1,
        }
    }

    /// Position 0..3 in [`Stream::ALL`].
    pub fn index(self) -> usize {
        match self {
            Stream::Rgb => 0,
            Stream::SlamLeft => 1,
            Stream::SlamRight => 2,
        }
    }

    /// The stream of a [`Stream::name`].
    pub fn from_name(name: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The stream of an Aria [`Stream::label`].
    pub fn from_label(label: &str) -> Option<Stream> {
        Stream::ALL.into_iter().find(|s| s.label() == label)
    }
}

impl std::fmt::Display for Stream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_labels_and_indices_round_trip() {
        for (i, s) in Stream::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(Stream::from_name(s.name()), Some(s));
            assert_eq!(Stream::from_label(s.label()), Some(s));
            assert_eq!(s.to_string(), s.name());
            let json = serde_json::to_string(&s).unwrap();
            assert_eq!(json, format!("\"{}\"", s.name()));
            assert_eq!(serde_json::from_str::<Stream>(&json).unwrap(), s);
        }
        assert_eq!(Stream::from_name("camera-rgb"), None);
        assert_eq!(Stream::from_label("camera-et"), None);
        assert_eq!(
            (Stream::Rgb.channels(), Stream::SlamLeft.channels()),
            (3, 1)
        );
    }
}
