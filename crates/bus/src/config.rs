//! Bus configuration: how a process joins the zenoh network and under which namespace.

use std::path::PathBuf;

use crate::BusError;

/// zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionMode {
    /// Talks directly to other peers (default; in-process pipelines need nothing else).
    #[default]
    Peer,
    /// Connects to a router and routes nothing itself.
    Client,
    /// Routes for others (what `egovox router` runs).
    Router,
}

impl SessionMode {
    fn as_str(self) -> &'static str {
        match self {
            SessionMode::Peer => "peer",
            SessionMode::Client => "client",
            SessionMode::Router => "router",
        }
    }
}

/// Everything needed to open a session; command-line flags map onto this one to one.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BusConfig {
    /// Key prefix of every topic, so several pipelines can share a router.
    pub namespace: String,
    pub mode: SessionMode,
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:0`.
    pub listen: Vec<String>,
    /// A zenoh JSON5 configuration file; the flags above are applied on top of it.
    pub config_file: Option<PathBuf>,
    /// Multicast scouting (off by default: peers find each other through explicit endpoints).
    pub multicast_scouting: bool,
    /// zenoh shared-memory transport for large payloads between processes on one host.
    pub shared_memory: bool,
}

impl Default for BusConfig {
    fn default() -> Self {
        Self {
            namespace: "egovox".to_string(),
            mode: SessionMode::Peer,
            connect: Vec::new(),
            listen: Vec::new(),
            config_file: None,
            multicast_scouting: false,
            shared_memory: false,
        }
    }
}

impl BusConfig {
    /// Checks the namespace is a plain key expression chunk path (no wildcards, no empty chunk).
    pub fn validate(&self) -> Result<(), BusError> {
        let ns = &self.namespace;
        let bad = ns.is_empty()
            || ns.starts_with('/')
            || ns.ends_with('/')
            || ns
                .split('/')
                .any(|c| c.is_empty() || c.contains(['*', '$', '?', '#']));
        if bad {
            return Err(BusError::Config(format!(
                "namespace {ns:?} must be non-empty chunks separated by '/', without wildcards"
            )));
        }
        Ok(())
    }

    /// Builds the zenoh configuration: the optional file first, then the explicit settings.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        self.validate()?;
        let mut cfg = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path).map_err(|e| {
                BusError::Config(format!("cannot load zenoh config: {e}: {}", path.display()))
            })?,
            None => zenoh::Config::default(),
        };
        let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
            cfg.insert_json5(key, &value)
                .map_err(|e| BusError::Config(format!("zenoh config {key} = {value}: {e}")))
        };
        // Explicit flags win over the file; the file wins over our defaults.
        if self.config_file.is_none() || self.mode != SessionMode::Peer {
            set(&mut cfg, "mode", format!("{:?}", self.mode.as_str()))?;
        }
        if !self.connect.is_empty() {
            set(&mut cfg, "connect/endpoints", json_list(&self.connect))?;
        }
        if !self.listen.is_empty() {
            set(&mut cfg, "listen/endpoints", json_list(&self.listen))?;
        } else if self.config_file.is_none() && self.mode == SessionMode::Peer {
            // A peer with no listen endpoint accepts nothing: in-process by default.
            set(&mut cfg, "listen/endpoints", "[]".into())?;
        }
        if self.config_file.is_none() || self.multicast_scouting {
            set(
                &mut cfg,
                "scouting/multicast/enabled",
                self.multicast_scouting.to_string(),
            )?;
        }
        if self.config_file.is_none() {
            // Realtime publishers are express + Drop: each sample takes a whole batch of the TX
            // queue, and zenoh's default of 2 batches per priority drops the frames of cameras
            // that fire together (plus their clock ticks) whenever the TX task is late by 1 ms.
            set(&mut cfg, "transport/link/tx/queue/size/data", "16".into())?;
        }
        if self.config_file.is_none() && self.mode == SessionMode::Client {
            // A client started before its router (containers come up in any order) waits for
            // it instead of failing at once; once connected, zenoh reconnects by itself.
            set(
                &mut cfg,
                "connect/timeout_ms",
                CLIENT_CONNECT_TIMEOUT_MS.to_string(),
            )?;
            set(&mut cfg, "connect/exit_on_failure", "true".into())?;
        }
        if self.shared_memory {
            set(&mut cfg, "transport/shared_memory/enabled", "true".into())?;
        } else if self.config_file.is_none() {
            set(&mut cfg, "transport/shared_memory/enabled", "false".into())?;
        }
        Ok(cfg)
    }
}

/// How long a client waits for its router at start (ms).
pub const CLIENT_CONNECT_TIMEOUT_MS: u64 = 30_000;

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_in_process_peer_without_scouting() {
        let cfg = BusConfig::default().to_zenoh().unwrap();
        assert_eq!(cfg.get_json("mode").unwrap(), "\"peer\"");
        assert_eq!(cfg.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert_eq!(cfg.get_json("listen/endpoints").unwrap(), "[]");
        assert_eq!(
            cfg.get_json("transport/link/tx/queue/size/data").unwrap(),
            "16"
        );
    }

    #[test]
    fn endpoints_are_applied() {
        let cfg = BusConfig {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            mode: SessionMode::Client,
            ..Default::default()
        }
        .to_zenoh()
        .unwrap();
        assert!(
            cfg.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7447")
        );
        assert!(
            cfg.get_json("listen/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:0")
        );
        assert_eq!(cfg.get_json("mode").unwrap(), "\"client\"");
    }

    #[test]
    fn bad_namespace_is_rejected() {
        for ns in ["", "a/*", "/x", "x/", "a//b"] {
            let cfg = BusConfig {
                namespace: ns.into(),
                ..Default::default()
            };
            assert!(cfg.validate().is_err(), "{ns:?} accepted");
        }
    }

    #[test]
    fn missing_config_file_names_the_path() {
        let cfg = BusConfig {
            config_file: Some("/nonexistent/z.json5".into()),
            ..Default::default()
        };
        let err = cfg.to_zenoh().unwrap_err().to_string();
        assert!(err.contains("/nonexistent/z.json5"), "{err}");
    }
}
