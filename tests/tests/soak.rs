//! A bounded soak: `egovox soak` loops the demo recording through the whole pipeline (replayer,
//! lifter, detector with the occupancy head on its 3D net pass, tracker, fuser, recorder,
//! evaluator) for six minutes in
//! lockstep. After the warm-up the live heap the process keeps grows less than 5 % (its RSS less
//! than 15 %), and no message is lost: every node that subscribes to a topic received
//! everything published on it, and no queue dropped anything. The report (JSON and PNG) is checked for what a reader relies on. It runs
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
    // Growth is the median over the last third of the windows after the warm-up against the
    // first third (`egovox_metrics::stats::Growth`, unit-tested on flat, leaking and
    // noisy series). A leak raises what the process keeps between snippets: the live heap's
    // window floor (bytes allocated and not freed, counted by the process's own allocator). It
    // is flat here after the warm-up: 127-133 MB from 120 s on in an eight-minute run, +2.95 %
    // in a loaded CI run. RSS adds what glibc keeps of freed memory in its arenas, which follows
    // how the snippets' transient buffers happen to overlap: with that flat heap its window
    // peaks swung between 330 and 370 MB, and a 5 % bound on them failed at +5.9 % while the
    // heap floor rose 2.95 %. So the heap floor is held to 5 %, and RSS to 15 %, which an
    // allocator blow-up or buffers kept across snippets exceed.
    let (rss, heap) = (&report["rss"], &report["heap"]);
    let growth = |m: &serde_json::Value, k: &str| {
        m[k]["growth"]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k} growth measured: {}", context()))
    };
    let memory = || {
        format!(
            "RSS peak {} -> {} MB, floor {} -> {} MB; live heap peak {} -> {} MB, floor {} -> {} MB",
            rss["peak"]["baseline_mb"],
            rss["peak"]["end_mb"],
            rss["floor"]["baseline_mb"],
            rss["floor"]["end_mb"],
            heap["peak"]["baseline_mb"],
            heap["peak"]["end_mb"],
            heap["floor"]["baseline_mb"],
            heap["floor"]["end_mb"],
        )
    };
    let kept = growth(heap, "floor");
    assert!(
        kept < 0.05,
        "the live heap floor grew {:.1} % after the warm-up ({}): {}",
        100.0 * kept,
        memory(),
        context()
    );
    let resident = growth(rss, "peak");
    assert!(
        resident < 0.15,
        "RSS grew {:.1} % after the warm-up ({}): {}",
        100.0 * resident,
        memory(),
        context()
    );
    for m in [rss, heap] {
        for k in ["peak", "floor"] {
            for f in ["growth", "slope_mb_per_min", "per_hour"] {
                assert!(m[k][f].as_f64().is_some(), "{k} {f}: {}", context());
            }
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
    // The detector got every volume the lifter lifted, across the loops, and the fuser every
    // occupancy volume the detector computed from them.
    let lifted = report["stages"]["lifter"]["topics"]["lifted"]["published"]
        .as_u64()
        .unwrap_or_else(|| panic!("the lifter published no volumes: {}", context()));
    assert!(
        lifted > 60,
        "{lifted} volumes in six minutes: {}",
        context()
    );
    assert_eq!(
        report["stages"]["detector"]["topics"]["lifted"]["received"],
        lifted,
        "{}",
        context()
    );
    let occupancy = &report["stages"]["detector"]["topics"]["pred/occupancy"]["published"];
    assert_eq!(occupancy.as_u64(), Some(lifted), "{}", context());
    assert_eq!(
        &report["stages"]["fuser"]["topics"]["pred/occupancy"]["received"],
        occupancy,
        "{}",
        context()
    );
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
    for stage in ["lifter", "detector", "tracker", "fuser"] {
        assert!(stdout.contains(stage), "{}", context());
    }
    // The soak's own summary (memory, CPU, per-stage table), for `--no-capture` runs.
    println!("{}", tail(&stdout, 4000));
}
