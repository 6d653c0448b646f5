//! The deployment files stay true to the binary: every container command in
//! `deploy/compose.yaml` parses as an `egovox` command line, every zenoh config in
//! `deploy/config/` loads, and every file the Dockerfile copies exists.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;

fn deploy() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// `deploy/compose.yaml` as JSON, through Python's yaml (the YAML anchors and merge keys need a
/// real parser); None where Python's yaml is missing.
fn compose_json() -> Option<serde_json::Value> {
    let script = "import json,sys,yaml; print(json.dumps(yaml.safe_load(open(sys.argv[1]))))";
    let out = Command::new("python3")
        .args(["-c", script])
        .arg(deploy().join("compose.yaml"))
        .output()
        .ok()?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("No module named 'yaml'"),
            "compose.yaml does not parse: {err}"
        );
        return None;
    }
    Some(serde_json::from_slice(&out.stdout).expect("yaml -> json"))
}

#[test]
fn compose_commands_parse_as_egovox_command_lines() {
    let Some(compose) = compose_json() else {
        if std::env::var_os("EGOVOX_SKIP_PYTHON").is_none() {
            panic!("python3 with yaml is needed (pip install pyyaml; .ci/run installs it)");
        }
        eprintln!("SKIPPED: EGOVOX_SKIP_PYTHON is set");
        return;
    };
    let services = compose["services"].as_object().expect("services");
    let mut nodes = Vec::new();
    for (name, svc) in services {
        let cmd: Vec<String> = svc["command"]
            .as_array()
            .unwrap_or_else(|| panic!("service {name} has no command list"))
            .iter()
            .map(|a| a.as_str().expect("string argument").to_string())
            .collect();
        // clap rejects unknown or malformed flags before it gets to --help
        let out = Command::new(egovox_bin())
            .args(&cmd)
            .arg("--help")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "service {name}: `egovox {}` does not parse:\n{}",
            cmd.join(" "),
            String::from_utf8_lossy(&out.stderr)
        );
        let node = svc["environment"]["EGOVOX_NODE"]
            .as_str()
            .unwrap_or_else(|| panic!("service {name} has no EGOVOX_NODE for its healthcheck"));
        assert_eq!(node, name, "healthcheck of {name} asks for another node");
        if name != "router" {
            assert!(
                cmd.contains(&"client".to_string()),
                "{name} is not a router client"
            );
            assert!(
                svc["depends_on"]
                    .as_array()
                    .is_some_and(|d| d.iter().any(|x| x == "router")),
                "{name} does not depend on the router"
            );
        }
        nodes.push(name.clone());
    }
    for want in [
        "router",
        "replayer",
        "lifter",
        "detector",
        "occupancy",
        "tracker",
        "fuser",
        "evaluator",
        "recorder",
        "viewer",
    ] {
        assert!(nodes.iter().any(|n| n == want), "no {want} service");
    }
    // only the viewer publishes ports, on the host's loopback
    for (name, svc) in services {
        if let Some(ports) = svc["ports"].as_array() {
            assert_eq!(name, "viewer");
            for p in ports {
                assert!(p.as_str().unwrap().starts_with("127.0.0.1:"), "{p}");
            }
        }
    }
}

#[test]
fn zenoh_configs_load() {
    let mut n = 0;
    for entry in std::fs::read_dir(deploy().join("config")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json5") {
            let cfg = egovox_bus::BusConfig {
                config_file: Some(path.clone()),
                ..Default::default()
            };
            cfg.to_zenoh()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 2, "router and client configs");
}

#[test]
fn dockerfile_copies_existing_files_and_checks_health() {
    let root = deploy().join("..");
    let text = std::fs::read_to_string(deploy().join("Dockerfile")).unwrap();
    let mut copies = 0;
    for line in text.lines().map(str::trim) {
        let Some(rest) = line.strip_prefix("COPY ") else {
            continue;
        };
        if rest.starts_with("--from") {
            continue;
        }
        let parts: Vec<&str> = rest.split_whitespace().collect();
        for src in &parts[..parts.len() - 1] {
            if *src != "." {
                assert!(root.join(src).exists(), "Dockerfile copies missing {src}");
            }
        }
        copies += 1;
    }
    assert!(copies >= 4);
    assert!(text.contains("USER egovox"), "runs as a non-root user");
    assert!(text.contains("HEALTHCHECK") && text.contains("egovox health"));
}
