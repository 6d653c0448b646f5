//! Write, read back, filter, and cross-check with the official mcap crate.

mod common;

use std::collections::BTreeMap;

use common::*;
use egovox_proto::v1;
use egovox_recording::testgen::{self, TestRecordingSpec, read_image_tag};
use egovox_recording::{
    Compression, ReadFilter, RecordingError, RecordingReader, RecordingWriter, TopicFilter,
    WriterOptions,
};

#[test]
fn roundtrip_every_message_bytes_topic_and_time() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(400);
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = dir.path().join(format!("rt-{compression:?}.mcap"));
        let summary = write_all(&path, options(256 << 10, compression), &sent);
        assert_eq!(summary.messages, 400);
        assert!(
            summary.chunks > 3,
            "{compression:?}: expected several chunks, got {}",
            summary.chunks
        );
        assert_eq!(summary.file_bytes, std::fs::metadata(&path).unwrap().len());
        assert_eq!(
            summary.payload_bytes,
            sent.iter().map(|m| m.data.len() as u64).sum::<u64>()
        );

        let reader = RecordingReader::open(&path).unwrap();
        assert!(reader.is_indexed());
        assert!(reader.recovery().is_none());
        assert_eq!(reader.message_count(), 400);
        let got: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
        assert_eq!(got.len(), sent.len());
        let mut seq: BTreeMap<String, u32> = BTreeMap::new();
        for (s, m) in sent.iter().zip(&got) {
            assert!(s.matches(m), "{compression:?}: {s:?} vs {m:?}");
            assert_eq!(&*m.schema_encoding, "protobuf");
            assert_eq!(&*m.message_encoding, "protobuf");
            // Sequence numbers count per channel from 0.
            let n = seq.entry(s.topic.clone()).or_insert(0);
            assert_eq!(m.sequence, *n);
            *n += 1;
        }
        let ch = reader.channels();
        let topics: Vec<&str> = ch.iter().map(|c| c.topic.as_str()).collect();
        assert_eq!(
            topics,
            [
                "gt/obbs",
                "sensor/points",
                "sensor/rgb/frame",
                "sensor/slam-left/frame"
            ]
        );
        assert!(ch.iter().all(|c| c.message_count == 100));
        assert_eq!(
            ch[0].first_log_time_ns,
            Some(1_000_000_000 + 3 * 10_000_000)
        );
        assert_eq!(
            reader.time_range(),
            Some((1_000_000_000, 1_000_000_000 + 399 * 10_000_000))
        );
        let chunks = reader.chunks();
        assert_eq!(chunks.len() as u64, summary.chunks);
        assert!(
            chunks
                .iter()
                .all(|c| c.compression == compression.mcap_name())
        );
        assert_eq!(chunks.iter().map(|c| c.message_count).sum::<u64>(), 400);
    }
}

#[test]
fn indexed_order_is_log_time_order_even_when_written_out_of_order() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ooo.mcap");
    // Each topic is written in one burst covering the whole time span, so every chunk overlaps
    // every other in time; two topics also share timestamps to test tie order.
    let mut sent = Vec::new();
    for (k, topic) in ["sensor/points", "gt/obbs", "sensor/rgb/frame"]
        .iter()
        .enumerate()
    {
        let ty = egovox_proto::topics::message_type_for_topic(topic).unwrap();
        for i in 0..150u64 {
            let t = if k == 2 {
                1_000 + i * 100
            } else {
                1_000 + i * 100 + 50 * k as u64
            };
            sent.push(Sent {
                topic: topic.to_string(),
                message_type: ty.into(),
                log_time_ns: t,
                publish_time_ns: t,
                data: noise(i * 7 + k as u64, 5_000),
            });
        }
    }
    // A late message far in the past.
    sent.push(Sent {
        topic: "gt/obbs".into(),
        message_type: "egovox.v1.Boxes".into(),
        log_time_ns: 5,
        publish_time_ns: 5,
        data: b"late".to_vec(),
    });
    write_all(&path, options(64 << 10, Compression::Zstd), &sent);
    let reader = RecordingReader::open(&path).unwrap();
    assert!(reader.chunks().len() > 10);
    let got: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
    assert_eq!(got.len(), sent.len());
    // Expected: a stable sort of the written order by log time (ties keep file order).
    let mut expected = sent.clone();
    expected.sort_by_key(|m| m.log_time_ns);
    for (e, g) in expected.iter().zip(&got) {
        assert!(
            e.matches(g),
            "expected {} @{}, got {} @{}",
            e.topic,
            e.log_time_ns,
            g.topic,
            g.log_time_ns
        );
    }
    assert_eq!(got[0].data, b"late");
    // Every chunk overlaps every other here, so the merge holds several at once.
    let mut it = reader.messages();
    let mut most = 0;
    while let Some(m) = it.next() {
        m.unwrap();
        most = most.max(it.buffered_chunks());
    }
    assert!(most > 2, "overlapping chunks are merged ({most})");
}

#[test]
fn sequential_recordings_stream_one_chunk_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seq.mcap");
    let spec = TestRecordingSpec {
        seconds: 5.0,
        writer: WriterOptions::default().with_chunk_size(256 << 10),
        ..Default::default()
    };
    testgen::write_test_recording(&path, &spec).unwrap();
    let reader = RecordingReader::open(&path).unwrap();
    assert!(reader.chunks().len() > 20);
    let mut it = reader.messages();
    let (mut n, mut most) = (0, 0);
    while let Some(m) = it.next() {
        m.unwrap();
        n += 1;
        most = most.max(it.buffered_chunks());
    }
    assert_eq!(n, reader.message_count());
    assert_eq!(
        most, 1,
        "chunks written in time order are decompressed one at a time"
    );
}

#[test]
fn time_window_topic_globs_and_seek_select_the_expected_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tg.mcap");
    let spec = TestRecordingSpec {
        seconds: 4.0,
        writer: WriterOptions::default().with_chunk_size(512 << 10),
        ..Default::default()
    };
    testgen::write_test_recording(&path, &spec).unwrap();
    let reader = RecordingReader::open(&path).unwrap();
    let count = |f: ReadFilter| {
        let mut n = 0;
        for m in reader.read(f) {
            m.unwrap();
            n += 1;
        }
        n
    };

    assert_eq!(count(ReadFilter::new()), 40 * 4 + 1);
    let sensor_one = TopicFilter::globs(["sensor/*"]).unwrap();
    assert_eq!(
        count(ReadFilter::new().topics(sensor_one)),
        40,
        "sensor/* is only sensor/points"
    );
    let sensor_all = TopicFilter::globs(["sensor/**"]).unwrap();
    assert_eq!(count(ReadFilter::new().topics(sensor_all)), 160);
    let frames = TopicFilter::globs(["sensor/*/frame"]).unwrap();
    assert_eq!(count(ReadFilter::new().topics(frames)), 120);
    let slam = TopicFilter::globs(["sensor/slam-*/frame", "gt/**"]).unwrap();
    assert_eq!(count(ReadFilter::new().topics(slam)), 81);
    let none = TopicFilter::globs(["pred/**"]).unwrap();
    assert_eq!(count(ReadFilter::new().topics(none)), 0);
    let pred = TopicFilter::predicate(|t| t == "sensor/rgb/frame");
    assert_eq!(count(ReadFilter::new().topics(pred)), 40);

    // [start + 1 s, start + 2 s): frames 10..19 of every stream and their points.
    let t0 = spec.start_ns;
    assert_eq!(
        count(ReadFilter::new().time_window(t0 + 1_000_000_000, t0 + 2_000_000_000)),
        40
    );
    // A window that starts just after rgb frame 10 excludes exactly that frame.
    let w = ReadFilter::new().time_window(spec.frame_time_ns(0, 10) + 1, t0 + 2_000_000_000);
    assert_eq!(count(w), 39);
    // Start of the window is inclusive, end exclusive.
    let w = ReadFilter::new().time_window(spec.frame_time_ns(0, 10), spec.frame_time_ns(0, 11));
    let msgs: Vec<_> = reader.read(w).map(|m| m.unwrap()).collect();
    assert_eq!(msgs.len(), 4);
    assert!(
        msgs.iter()
            .all(|m| m.log_time_ns >= spec.frame_time_ns(0, 10)
                && m.log_time_ns < spec.frame_time_ns(0, 11))
    );
    assert_eq!(count(ReadFilter::new().time_window(10, 5)), 0);
    let w = ReadFilter::new()
        .time_window(t0, t0 + 500_000_000)
        .topics(TopicFilter::globs(["gt/*"]).unwrap());
    assert_eq!(count(w), 1);

    // Seek: starting at frame 30 yields frames 30..39 of everything.
    let mut it = reader.read(ReadFilter::new().starting_at(spec.frame_time_ns(0, 30)));
    assert_eq!(it.by_ref().count(), 40);
    it.seek(spec.frame_time_ns(0, 35));
    let after: Vec<_> = it.map(|m| m.unwrap()).collect();
    assert_eq!(after.len(), 20);
    assert_eq!(after[0].log_time_ns, spec.frame_time_ns(0, 35));
    assert_eq!(&*after[0].topic, "sensor/rgb/frame");
    let mut it = reader.messages();
    it.next();
    it.seek(0);
    assert_eq!(it.count(), 161, "seeking back restarts from the beginning");
}

#[test]
fn testgen_content_is_checkable_and_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    let spec = TestRecordingSpec {
        seconds: 2.0,
        recording_id: "det".into(),
        ..Default::default()
    };
    let sa = testgen::write_test_recording(&a, &spec).unwrap();
    let sb = testgen::write_test_recording(&b, &spec).unwrap();
    assert_eq!(sa, sb);
    assert_eq!(
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        "same spec, same bytes"
    );
    assert_eq!(sa.topics, spec.expected_counts());

    let reader = RecordingReader::open(&a).unwrap();
    assert_eq!(reader.recording_id(), Some("det"));
    assert_eq!(reader.library(), egovox_recording::LIBRARY);
    let mut last = 0;
    let mut frames = 0;
    for m in reader.messages() {
        let m = m.unwrap();
        assert!(
            m.log_time_ns > last || m.log_time_ns == spec.start_ns,
            "total order"
        );
        last = m.log_time_ns;
        match &*m.message_type {
            "egovox.v1.CameraFrame" => {
                let f: v1::CameraFrame = m.decode().unwrap();
                let h = f.header.unwrap();
                assert_eq!(h.stamp_ns as u64, m.log_time_ns);
                assert_eq!(h.recording_id, "det");
                let idx = spec
                    .streams
                    .iter()
                    .position(|s| s.name == f.stream)
                    .unwrap();
                assert_eq!(m.log_time_ns, spec.frame_time_ns(idx, h.seq));
                let img = f.image.unwrap();
                let tag = read_image_tag(&img.data).unwrap();
                assert_eq!((tag.stream_index as usize, tag.frame as u64), (idx, h.seq));
                let s = &spec.streams[idx];
                assert_eq!(
                    img.data,
                    testgen::image_pattern(
                        idx as u8,
                        h.seq as u32,
                        s.width,
                        s.height,
                        s.format.channels()
                    )
                );
                let cal = f.calibration.unwrap();
                assert_eq!(cal.model, v1::CameraModel::Fisheye624 as i32);
                assert_eq!(cal.params.len(), 15);
                assert_eq!((cal.width, cal.height), (s.width, s.height));
                if f.stream == "slam-left" {
                    assert!((cal.params[0] - 120.54624061909175).abs() < 1e-12);
                    assert_eq!(cal.valid_radius, 165.0);
                }
                let g = f.gravity_world.unwrap();
                assert_eq!((g.x, g.y, g.z), (0.0, 0.0, -9.81));
                let p = f.t_world_device.unwrap();
                assert!((p.tz - 1.6).abs() < 0.02);
                frames += 1;
            }
            "egovox.v1.PointObservations" => {
                let p: v1::PointObservations = m.decode().unwrap();
                assert_eq!(p.uid.len(), spec.points_per_frame);
                assert_eq!(p.xyz_world.len(), 3 * spec.points_per_frame);
                assert_eq!(p.header.unwrap().stamp_ns as u64, m.log_time_ns);
            }
            "egovox.v1.Boxes" => {
                let b: v1::Boxes = m.decode().unwrap();
                assert!(b.boxes.len() >= 3);
                assert_eq!(m.log_time_ns, spec.start_ns);
            }
            other => panic!("unexpected type {other}"),
        }
    }
    assert_eq!(frames, 60);
}

#[test]
fn mcap_crate_reads_what_we_write() {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(300);
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let path = dir.path().join(format!("x-{compression:?}.mcap"));
        let summary = write_all(&path, options(128 << 10, compression), &sent);
        let bytes = std::fs::read(&path).unwrap();

        // Linear read with every CRC checked: data section, chunks and summary.
        let mut r = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_validate_chunk_crcs(true)
                .with_validate_data_section_crc(true)
                .with_validate_summary_section_crc(true),
        );
        let mut fed = 0;
        let mut messages = 0;
        while let Some(ev) = r.next_event() {
            match ev.unwrap() {
                LinearReadEvent::ReadRequest(n) => {
                    let n = n.min(bytes.len() - fed);
                    r.insert(n).copy_from_slice(&bytes[fed..fed + n]);
                    r.notify_read(n);
                    fed += n;
                }
                LinearReadEvent::Record { opcode, .. } => messages += (opcode == 0x05) as u64,
            }
        }
        assert_eq!(messages, 300, "{compression:?}");

        // Summary and indexed log-time read.
        let s = mcap::Summary::read(&bytes).unwrap().unwrap();
        let stats = s.stats.as_ref().unwrap();
        assert_eq!(stats.message_count, 300);
        assert_eq!(stats.chunk_count as u64, summary.chunks);
        assert_eq!(s.chunk_indexes.len() as u64, summary.chunks);
        assert_eq!(s.metadata_indexes.len(), 1);
        assert_eq!(s.schemas.len(), 3, "one schema per message type");
        for schema in s.schemas.values() {
            assert_eq!(schema.encoding, "protobuf");
            assert_eq!(&schema.data[..], egovox_proto::FILE_DESCRIPTOR_SET);
        }
        let got: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(got.len(), 300);
        for (e, g) in sent.iter().zip(&got) {
            assert_eq!(e.topic, g.channel.topic);
            assert_eq!(e.log_time_ns, g.log_time);
            assert_eq!(&e.data[..], &g.data[..]);
        }
        // Message indexes point at the right messages.
        for ci in &s.chunk_indexes {
            let idx = s.read_message_indexes(&bytes, ci).unwrap();
            let n: usize = idx.values().map(Vec::len).sum();
            for (ch, entries) in &idx {
                for e in entries {
                    let m = s.seek_message(&bytes, ci, e).unwrap();
                    assert_eq!(m.channel.id, ch.id);
                    assert_eq!(m.log_time, e.log_time);
                }
            }
            assert!(n > 0);
        }
        let md = mcap::read::metadata(&bytes, &s.metadata_indexes[0]).unwrap();
        assert_eq!(md.name, "egovox");
    }
}

#[test]
fn files_from_the_mcap_crate_are_read_in_log_time_order() {
    use std::collections::BTreeMap as Map;
    let dir = tempfile::tempdir().unwrap();
    for (name, chunked, compression) in [
        ("unchunked", false, None),
        ("lz4", true, Some(mcap::Compression::Lz4)),
        ("zstd", true, Some(mcap::Compression::Zstd)),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let mut w = mcap::WriteOptions::new()
            .use_chunks(chunked)
            .compression(compression)
            .chunk_size(Some(8 << 10))
            .create(std::io::BufWriter::new(
                std::fs::File::create(&path).unwrap(),
            ))
            .unwrap();
        let schema = w
            .add_schema(
                "egovox.v1.Boxes",
                "protobuf",
                egovox_proto::FILE_DESCRIPTOR_SET,
            )
            .unwrap();
        let a = w
            .add_channel(schema, "gt/obbs", "protobuf", &Map::new())
            .unwrap();
        let b = w
            .add_channel(0, "raw/bytes", "application/octet-stream", &Map::new())
            .unwrap();
        // Interleaved, with b running 500 ns behind a: the file is not in log-time order.
        let mut expected = Vec::new();
        for i in 0..200u64 {
            for (ch, t) in [
                (a, 10_000 + i * 1_000),
                (b, 9_500 + i * 1_000 + 1_000 * (i % 3)),
            ] {
                let data = noise(i + ch as u64 * 1000, 300);
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ch,
                        sequence: i as u32,
                        log_time: t,
                        publish_time: t,
                    },
                    &data,
                )
                .unwrap();
                expected.push((t, ch, data));
            }
        }
        w.finish().unwrap();
        drop(w);
        let reader = RecordingReader::open(&path).unwrap();
        assert!(
            reader.recovery().is_none(),
            "{name}: {:?}",
            reader.recovery()
        );
        assert_eq!(reader.is_indexed(), chunked, "{name}");
        assert_eq!(reader.message_count(), 400, "{name}");
        if !chunked {
            assert_eq!(reader.unchunked_message_count(), 400);
        }
        expected.sort_by_key(|e| e.0);
        let got: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
        assert_eq!(got.len(), 400);
        for (e, g) in expected.iter().zip(&got) {
            assert_eq!(
                (e.0, e.1, &e.2),
                (g.log_time_ns, g.channel_id, &g.data),
                "{name}"
            );
        }
        let raw = reader
            .channels()
            .iter()
            .find(|c| c.topic == "raw/bytes")
            .unwrap();
        assert_eq!(raw.message_type, "");
        assert_eq!(raw.message_count, 200);
    }
}

#[test]
fn custom_schema_channels_and_write_errors() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("custom.mcap");
    let mut w =
        RecordingWriter::create(&path, WriterOptions::default().with_recording_id("c1")).unwrap();
    w.add_channel(
        "debug/json",
        "egovox.debug.Note",
        "jsonschema",
        br#"{"type":"object"}"#,
        "json",
    )
    .unwrap();
    w.write("debug/json", "egovox.debug.Note", 10, 10, br#"{"a":1}"#)
        .unwrap();
    let boxes = v1::Boxes {
        frame_id: "world".into(),
        ..Default::default()
    };
    w.write_message("gt/obbs", 20, 21, &boxes).unwrap();
    let e = w
        .write("debug/json", "egovox.v1.Boxes", 30, 30, b"")
        .unwrap_err();
    assert!(matches!(e, RecordingError::ChannelMismatch { .. }), "{e}");
    assert_eq!(w.messages_written(), 2);
    w.finish().unwrap();

    let reader = RecordingReader::open(&path).unwrap();
    assert_eq!(reader.recording_id(), Some("c1"));
    let msgs: Vec<_> = reader.messages().map(|m| m.unwrap()).collect();
    assert_eq!(&*msgs[0].message_type, "egovox.debug.Note");
    assert_eq!(&*msgs[0].schema_encoding, "jsonschema");
    assert_eq!(&*msgs[0].message_encoding, "json");
    assert_eq!(msgs[1].decode::<v1::Boxes>().unwrap(), boxes);
    assert_eq!(msgs[1].publish_time_ns, 21);
}

#[test]
fn disk_full_on_dev_full_names_the_path() {
    let dev_full = std::path::Path::new("/dev/full");
    if !dev_full.exists() {
        return;
    }
    // Every write to /dev/full fails with ENOSPC: the header already, or the first chunk.
    let err =
        match RecordingWriter::create(dev_full, WriterOptions::default().with_chunk_size(1024)) {
            Err(e) => e,
            Ok(mut w) => (0..100u64)
                .find_map(|i| {
                    w.write(
                        "sensor/points",
                        "egovox.v1.PointObservations",
                        i,
                        i,
                        &[0u8; 2048],
                    )
                    .err()
                })
                .expect("writing to /dev/full must fail"),
        };
    let msg = err.to_string();
    assert!(matches!(err, RecordingError::Write { .. }), "{msg}");
    assert!(msg.contains("No space left"), "{msg}");
    assert!(msg.ends_with("/dev/full"), "{msg}");
}

#[test]
fn compression_threads_do_not_change_the_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let sent = workload(200);
    for compression in [Compression::Zstd, Compression::Lz4] {
        let files: Vec<Vec<u8>> = [0u32, 1, 3]
            .iter()
            .map(|&threads| {
                let path = dir.path().join(format!("t{threads}-{compression:?}.mcap"));
                let opts = options(100 << 10, compression).with_compression_threads(threads);
                write_all(&path, opts, &sent);
                std::fs::read(&path).unwrap()
            })
            .collect();
        assert_eq!(files[0], files[1], "{compression:?}: 0 vs 1 thread");
        assert_eq!(files[0], files[2], "{compression:?}: 0 vs 3 threads");
    }
}
