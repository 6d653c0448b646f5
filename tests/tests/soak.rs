//! A bounded soak: `egovox soak` loops the demo recording through the whole pipeline (replayer,
//! lifter, detector, occupancy, tracker, fuser, recorder, evaluator) for six minutes in
//! lockstep. After the warm-up the process's RSS grows less than 5 %, and no message is lost:
//! every node that subscribes to a topic received everything published on it, and no queue
//! dropped anything. The report (JSON and PNG) is checked for what a reader relies on. It runs
//! alone (see `.config/nextest.toml`): the growth it measures is this process's, not the load of
//! tests beside it.

mod common;

use std::time::Duration;

use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn six_minutes_in_lockstep_without_growth_or_loss() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("soak");
    let ns = unique_namespace("soak");
    let mut soak = Proc::spawn(
        "soak",
        dir.path(),
        &[
            "soak",
            "--duration",
            "6m",
            "--interval",
            "10s",
            // Lockstep runs a pass about every minute here (debug build): the fuser's grid and
            // the caches fill during the first passes, and RSS climbs for about 150 s before it
            // levels off (an eight-minute run: 231 MB at 10 s, about 340 MB from 150 s on, then
            // flat within +-7 %; last third against first third after 120 s: +1.3 %). The
            // windows compared start after that ramp.
            "--warmup",
            "180s",
            "--pace",
            "lockstep",
            "--rate",
            "0",
            // A snippet a second: half the model work of the demo, so that even a loaded
            // machine loops the recording within the six minutes.
            "--stride",
            "1.0",
            "--out",
            out.to_str().unwrap(),
            "--namespace",
            &ns,
        ],
    );
    // Five minutes plus the model loads and the drain at the end; a loaded machine is slower.
    soak.expect_success(Duration::from_secs(900)).await;

    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("soak.json")).unwrap()).unwrap();
    let context = || format!("{}\n{}", soak.describe(), tail(&soak.stdout(), 4000));
    assert_eq!(report["pace"], "lockstep", "{}", context());
    assert!(
        report["passes"].as_u64().unwrap() >= 2,
        "the recording must loop at least once in six minutes: {}",
        context()
    );
    // One sample per 10 s window plus the one after the drain.
    let samples = report["samples"].as_array().unwrap();
    assert!(
        (36..=39).contains(&samples.len()),
        "{} samples: {}",
        samples.len(),
        context()
    );
    // Growth is the median window peak of RSS, last third after the warm-up against the first
    // (the report also has the window floors and the same for the live heap, printed on failure).
    let (rss, heap) = (&report["rss"], &report["heap"]);
    let growth = rss["growth"]
        .as_f64()
        .unwrap_or_else(|| panic!("no RSS growth measured: {}", context()));
    assert!(
        growth < 0.05,
        "RSS grew {:.1} % after the warm-up (peak {} -> {} MB, floor {} -> {} MB; live heap peak {} -> {} MB, floor {} -> {} MB): {}",
        100.0 * growth,
        rss["peak"]["baseline_mb"],
        rss["peak"]["end_mb"],
        rss["floor"]["baseline_mb"],
        rss["floor"]["end_mb"],
        heap["peak"]["baseline_mb"],
        heap["peak"]["end_mb"],
        heap["floor"]["baseline_mb"],
        heap["floor"]["end_mb"],
        context()
    );
    for m in [rss, heap] {
        for k in ["peak", "floor"] {
            assert!(m[k]["growth"].as_f64().is_some(), "{k}: {}", context());
        }
    }
    assert_eq!(
        report["lost"]["total"],
        0,
        "lost messages: {} ({})",
        report["lost"]["by_topic"],
        context()
    );
    // Every stage of the pipeline processed inputs, and none was dropped or rejected.
    for stage in [
        "lifter",
        "detector",
        "occupancy",
        "tracker",
        "fuser",
        "recorder",
        "evaluator",
    ] {
        let s = &report["stages"][stage];
        assert!(
            s["inputs"].as_u64().unwrap_or(0) > 0,
            "{stage} processed nothing: {}",
            context()
        );
        assert_eq!(s["dropped"], 0, "{stage}: {}", context());
        assert_eq!(s["rejected"], 0, "{stage}: {}", context());
        assert!(s["p99_ms"].as_f64().unwrap() >= s["p50_ms"].as_f64().unwrap());
    }
    // The detector and the occupancy node got every volume the lifter lifted, across the loops.
    let lifted = report["stages"]["lifter"]["topics"]["lifted"]["published"]
        .as_u64()
        .unwrap_or_else(|| panic!("the lifter published no volumes: {}", context()));
    assert!(
        lifted > 60,
        "{lifted} volumes in six minutes: {}",
        context()
    );
    for stage in ["detector", "occupancy"] {
        assert_eq!(
            report["stages"][stage]["topics"]["lifted"]["received"],
            lifted,
            "{stage}: {}",
            context()
        );
    }
    assert!(
        report["evaluation"]["detection"]["snippet"]["map"]
            .as_f64()
            .is_some(),
        "{}",
        context()
    );

    // The plot: a PNG of four stacked charts.
    let png = std::fs::read(out.join("soak.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!((width, height), (900, 4 * 360));
    // The summary names every stage.
    let stdout = soak.stdout();
    for stage in ["lifter", "detector", "occupancy", "tracker", "fuser"] {
        assert!(stdout.contains(stage), "{}", context());
    }
    // The soak's own summary (memory, CPU, per-stage table), for `--no-capture` runs.
    println!("{}", tail(&stdout, 4000));
}
