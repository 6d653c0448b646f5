//! The viewer node on an in-process bus, seen through a WebSocket client speaking the Foxglove
//! protocol: the tracked boxes it serves are the tracker's, a client that joins late gets the
//! current scene at once, and a client that never reads loses messages (counted) without
//! holding up anyone else.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

use egovox_bus::Pace;
use egovox_bus::harness::Harness;
use egovox_geom::{CameraCalibration, CameraModelKind, Obb, Se3};
use egovox_proto::{topics, v1};
use egovox_viewer::{Listeners, ViewerConfig, ViewerSummary};
use foxglove::messages as fg;
use futures_util::{SinkExt, StreamExt};
use prost::Message as _;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

const T: Duration = Duration::from_secs(20);

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A minimal Foxglove WebSocket client.
struct FoxClient {
    ws: Ws,
    /// topic -> (channel id, schema name)
    channels: HashMap<String, (u32, String)>,
}

impl FoxClient {
    async fn connect(addr: SocketAddr) -> Self {
        let mut req = format!("ws://{addr}/").into_client_request().unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.websocket.v1".parse().unwrap(),
        );
        let (mut ws, resp) = tokio_tungstenite::connect_async(req)
            .await
            .expect("handshake");
        assert_eq!(
            resp.headers().get("Sec-WebSocket-Protocol").unwrap(),
            "foxglove.websocket.v1"
        );
        let mut channels = HashMap::new();
        let mut got_info = false;
        while !got_info || channels.is_empty() {
            let msg = tokio::time::timeout(T, ws.next())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            let Message::Text(text) = msg else {
                panic!("binary before advertise")
            };
            let v: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
            match v["op"].as_str().unwrap() {
                "serverInfo" => got_info = true,
                "advertise" => {
                    for c in v["channels"].as_array().unwrap() {
                        assert_eq!(c["encoding"], "protobuf");
                        assert_eq!(c["schemaEncoding"], "protobuf");
                        assert!(c["schema"].as_str().unwrap().len() > 100);
                        channels.insert(
                            c["topic"].as_str().unwrap().to_string(),
                            (
                                c["id"].as_u64().unwrap() as u32,
                                c["schemaName"].as_str().unwrap().to_string(),
                            ),
                        );
                    }
                }
                other => panic!("unexpected op {other}"),
            }
        }
        Self { ws, channels }
    }

    async fn subscribe(&mut self, subscription: u32, topic: &str) {
        let (id, _) = self.channels[topic];
        let msg = serde_json::json!({"op": "subscribe", "subscriptions": [{"id": subscription, "channelId": id}]});
        self.ws
            .send(Message::Text(msg.to_string().into()))
            .await
            .unwrap();
    }

    /// The next message data frame: (subscription, timestamp, payload).
    async fn next_data(&mut self, within: Duration) -> Option<(u32, u64, Vec<u8>)> {
        loop {
            let msg = tokio::time::timeout(within, self.ws.next())
                .await
                .ok()??
                .ok()?;
            if let Message::Binary(b) = msg {
                assert_eq!(b[0], 0x01, "message data opcode");
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                let ts = u64::from_le_bytes(b[5..13].try_into().unwrap());
                return Some((sub, ts, b[13..].to_vec()));
            }
        }
    }
}

fn header(stamp_ns: i64) -> Option<v1::Header> {
    Some(v1::Header {
        stamp_ns,
        seq: 0,
        recording_id: String::new(),
    })
}

/// Three separated boxes: chair (3), table (0), sofa (10).
fn truth() -> Vec<(Obb, i32)> {
    use nalgebra::Vector3;
    vec![
        (
            Obb::from_center_size_yaw(
                Vector3::new(1.0, 2.0, 0.45),
                Vector3::new(0.5, 0.5, 0.9),
                0.3,
            ),
            3,
        ),
        (
            Obb::from_center_size_yaw(
                Vector3::new(-1.5, 3.0, 0.4),
                Vector3::new(1.2, 0.8, 0.8),
                -0.2,
            ),
            0,
        ),
        (
            Obb::from_center_size_yaw(
                Vector3::new(0.5, -2.0, 0.45),
                Vector3::new(2.0, 0.9, 0.9),
                1.0,
            ),
            10,
        ),
    ]
}

fn boxes(stamp_ns: i64, jitter: f64) -> v1::Boxes {
    let boxes = truth()
        .iter()
        .map(|(obb, class)| {
            let c = obb.center().coords + nalgebra::Vector3::new(jitter, -jitter, 0.0);
            let b = Obb::new(
                nalgebra::Isometry3::from_parts(c.into(), obb.t_world_object.rotation),
                obb.size,
            )
            .unwrap();
            v1::OrientedBox::from_obb(&b, *class, "", -1, 0.8)
        })
        .collect();
    v1::Boxes {
        header: header(stamp_ns),
        boxes,
        window_start_ns: stamp_ns - 900_000_000,
        window_end_ns: stamp_ns,
        frame_id: "world".into(),
        grid: None,
    }
}

fn frame(k: i64, bytes: usize) -> v1::CameraFrame {
    let cal = CameraCalibration::new(
        "camera-rgb",
        CameraModelKind::Linear,
        vec![50.0, 50.0, 32.0, 24.0],
        64,
        48,
        0.0,
        0.0,
        Se3::identity(),
        "",
    )
    .unwrap();
    v1::CameraFrame {
        header: header(k * 100_000_000),
        stream: "rgb".into(),
        image: Some(v1::Image {
            encoding: v1::ImageEncoding::Jpeg as i32,
            width: 64,
            height: 48,
            data: (0..bytes).map(|i| (i * 31 + k as usize) as u8).collect(),
        }),
        calibration: Some((&cal).into()),
        t_world_device: Some(v1::Pose {
            qw: 1.0,
            tx: 0.05 * k as f64,
            tz: 1.5,
            ..Default::default()
        }),
        gravity_world: None,
        exposure_ns: 0,
    }
}

async fn start_viewer(
    h: &Harness,
    backlog: usize,
) -> (
    SocketAddr,
    SocketAddr,
    tokio::task::JoinHandle<ViewerSummary>,
) {
    let cfg = ViewerConfig {
        ws_addr: "127.0.0.1:0".parse().unwrap(),
        http_addr: "127.0.0.1:0".parse().unwrap(),
        backlog,
        stop_on_eos: false,
    };
    let listeners = Listeners::bind(&cfg).await.unwrap();
    let (ws, http) = (listeners.ws_addr(), listeners.http_addr());
    let (tx, rx) = tokio::sync::oneshot::channel();
    h.spawn("viewer", Pace::Lockstep, move |ctx| async move {
        let s = egovox_viewer::run(ctx, cfg, listeners)
            .await
            .map_err(|e| e.to_string())?;
        let _ = tx.send(s);
        Ok(())
    })
    .await
    .unwrap();
    let summary = tokio::spawn(async move { rx.await.expect("viewer stopped with an error") });
    (ws, http, summary)
}

async fn http_get(addr: SocketAddr, path: &str) -> (String, Vec<u8>) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let end = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    (
        String::from_utf8_lossy(&buf[..end]).into_owned(),
        buf[end + 4..].to_vec(),
    )
}

/// Entity id -> cube centre of a tracked-boxes SceneUpdate.
fn entities(u: &fg::SceneUpdate) -> HashMap<String, [f64; 3]> {
    u.entities
        .iter()
        .map(|e| {
            let p = e.cubes[0].pose.unwrap().position.unwrap();
            (e.id.clone(), [p.x, p.y, p.z])
        })
        .collect()
}

fn scene_entities(scene: &v1::Boxes) -> HashMap<String, [f64; 3]> {
    scene
        .boxes
        .iter()
        .map(|b| {
            let p = b.t_world_object.unwrap();
            (format!("track-{}", b.instance_id), [p.tx, p.ty, p.tz])
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scene_update_matches_the_tracker_and_late_clients_get_it_at_once() {
    let h = Harness::new().await.unwrap();
    h.spawn("tracker", Pace::Lockstep, |ctx| async move {
        egovox_tracker::run(ctx, Default::default())
            .await
            .map(|_| ())
            .map_err(|e| e.to_string())
    })
    .await
    .unwrap();
    let (ws, http, _summary) = start_viewer(&h, 256).await;
    let mut a = FoxClient::connect(ws).await;
    assert_eq!(a.channels["/scene/obbs"].1, "foxglove.SceneUpdate");
    assert_eq!(a.channels["/sensor/points"].1, "foxglove.PointCloud");
    assert_eq!(a.channels["/tf"].1, "foxglove.FrameTransforms");
    a.subscribe(1, "/scene/obbs").await;

    let gt = h.publisher::<v1::Boxes>(topics::GT_OBBS).await.unwrap();
    gt.put(&boxes(0, 0.0), 0).await.unwrap();
    let pred = h.publisher::<v1::Boxes>(topics::PRED_OBBS).await.unwrap();
    for k in 1..=8i64 {
        let t = k * 500_000_000;
        pred.put(&boxes(t, 0.01 * (k % 3) as f64), t as u64)
            .await
            .unwrap();
    }
    h.tick(8 * 500_000_000, false).await.unwrap();
    h.wait_progress("tracker", 8 * 500_000_000, T)
        .await
        .unwrap();
    let scene = h
        .bus()
        .query::<v1::SceneQuery, v1::Boxes>(topics::SCENE_OBBS, &v1::SceneQuery {}, T)
        .await
        .unwrap()
        .remove(0);
    assert_eq!(scene.boxes.len(), 3, "the tracker confirms the three boxes");
    let want = scene_entities(&scene);

    // Client A sees the tracker's scene: same track ids, same poses.
    let mut matched = false;
    while let Some((sub, _, data)) = a.next_data(Duration::from_secs(5)).await {
        assert_eq!(sub, 1);
        let got = entities(&fg::SceneUpdate::decode(data.as_slice()).unwrap());
        if got.len() == want.len()
            && want.iter().all(|(id, p)| {
                got.get(id)
                    .is_some_and(|q| (0..3).all(|i| (p[i] - q[i]).abs() < 1e-9))
            })
        {
            matched = true;
            break;
        }
    }
    assert!(
        matched,
        "no SceneUpdate equal to the tracker's scene {want:?}"
    );

    // Client B joins after the last update: it is sent the current scene on subscribing.
    let mut b = FoxClient::connect(ws).await;
    b.subscribe(7, "/scene/obbs").await;
    b.subscribe(8, "/gt/obbs").await;
    let mut seen = HashMap::new();
    while seen.len() < 2 {
        let (sub, ts, data) = b
            .next_data(T)
            .await
            .expect("late client gets the scene at once");
        assert!(
            ts <= 8 * 500_000_000,
            "snapshot stamped {ts} ns, outside the stream's log times"
        );
        seen.insert(sub, fg::SceneUpdate::decode(data.as_slice()).unwrap());
    }
    let late = entities(&seen[&7]);
    assert_eq!(
        late.keys().collect::<std::collections::BTreeSet<_>>(),
        want.keys().collect()
    );
    let u = &seen[&7].entities[0];
    assert!(
        u.texts[0].text.contains(' '),
        "label is 'class prob': {}",
        u.texts[0].text
    );
    assert_eq!(seen[&8].entities.len(), 3, "GT boxes on their own topic");

    // The web page's state says the same.
    let (head, body) = http_get(http, "/api/state").await;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let state: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(state["status"]["tracks"], 3);
    assert_eq!(state["status"]["gt_boxes"], 3);
    assert_eq!(state["status"]["snippets"], 8);
    assert_eq!(state["status"]["clients"], 2);
    let (head, _) = http_get(http, "/nope").await;
    assert!(head.starts_with("HTTP/1.1 404"), "{head}");
    let (head, _) = http_get(http, "/api/image").await;
    assert!(head.starts_with("HTTP/1.1 404"), "no image yet: {head}");
    h.shutdown();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_loses_messages_counted_and_holds_up_nobody() {
    let h = Harness::new().await.unwrap();
    let mut stats = h.capture::<v1::NodeStatus>("stats/viewer").await.unwrap();
    let (ws, http, summary) = start_viewer(&h, 4).await;
    let mut fast = FoxClient::connect(ws).await;
    fast.subscribe(1, "/sensor/rgb/image").await;
    let mut slow = FoxClient::connect(ws).await;
    slow.subscribe(1, "/sensor/rgb/image").await;
    // The slow client is never read again: its socket buffers fill, then its queue drops.
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<i64>();
    let reader = tokio::spawn(async move {
        let mut last = -1i64;
        let want = done_rx.await.unwrap();
        while let Some((_, _, data)) = fast.next_data(T).await {
            let img = fg::CompressedImage::decode(data.as_slice()).unwrap();
            let t = img.timestamp.unwrap();
            last = t.sec() as i64 * 1_000_000_000 + t.nsec() as i64;
            if last >= want {
                break;
            }
        }
        (fast, last)
    });
    let frames = h
        .publisher::<v1::CameraFrame>(&topics::camera_frame_topic("rgb"))
        .await
        .unwrap();
    let n = 120i64;
    for k in 1..=n {
        frames
            .put(&frame(k, 256 * 1024), (k * 100_000_000) as u64)
            .await
            .unwrap();
        // a camera's pace, a little faster: the viewer keeps up, the slow client cannot
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    done_tx.send(n * 100_000_000).unwrap();
    let (_fast, last) = reader.await.unwrap();
    assert_eq!(
        last,
        n * 100_000_000,
        "the reading client got the newest frame"
    );

    // Drops show in the node's stats under `foxglove`.
    let deadline = tokio::time::Instant::now() + T;
    let mut dropped = 0;
    while dropped == 0 && tokio::time::Instant::now() < deadline {
        if let Some((_, _, Ok(s))) = stats.next(Duration::from_secs(3)).await {
            dropped = s
                .topics
                .iter()
                .find(|t| t.key == "foxglove")
                .map_or(0, |t| t.dropped);
        }
    }
    assert!(
        dropped > 0,
        "drops for the slow client are counted in stats/viewer"
    );
    let (_, body) = http_get(http, "/api/state").await;
    let state: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(state["status"]["dropped"].as_u64().unwrap() >= dropped);
    drop(slow);
    h.shutdown();
    let s = summary.await.unwrap();
    assert!(s.client_drops >= dropped, "{s:?}");
}
