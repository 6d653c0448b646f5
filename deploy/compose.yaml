# egovox as one container per node on a zenoh network whose hub is `egovox router`.
#   docker compose -f deploy/compose.yaml up --build
# The replayer loops the shipped demo recording at 10 Hz in real time; the viewer's ports are
# published on the host's loopback only (http://127.0.0.1:8080, ws://127.0.0.1:8765).
# Every node is a zenoh client of the router (deploy/config/client.json5); nothing but the router
# listens on the container network. The same topology runs in the test
# tests/tests/netns_topology.rs with network namespaces instead of containers.

x-node: &node
  image: egovox:latest
  restart: unless-stopped
  depends_on: [router]
  environment: &env
    EGOVOX_ROUTER: tcp/router:7447
    EGOVOX_NAMESPACE: egovox

services:
  router:
    build: { context: .., dockerfile: deploy/Dockerfile }
    image: egovox:latest
    restart: unless-stopped
    command: [router, --zenoh-config, /etc/egovox/router.json5, --listen, tcp/0.0.0.0:7447]
    environment: { EGOVOX_NODE: router, EGOVOX_ROUTER: tcp/127.0.0.1:7447 }

  replayer:
    <<: *node
    command: [replay, recordings/sim-demo.mcap, --loop, --pace, realtime, --rate, "1",
              --wait-for, lifter, tracker, recorder, --timeout, "300",
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: replayer }

  lifter:
    <<: *node
    command: [node, lifter, --pace, realtime, --stride, "0.5",
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: lifter }

  detector:
    <<: *node
    command: [node, detector, --pace, realtime, --follow, lifter,
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: detector }

  occupancy:
    <<: *node
    command: [node, occupancy, --pace, realtime, --follow, lifter,
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: occupancy }

  tracker:
    <<: *node
    command: [node, tracker, --pace, realtime, --follow, detector,
              --state, /var/lib/egovox/tracker.json, --snapshot-every, "10",
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: tracker }
    volumes: [tracker-state:/var/lib/egovox]

  fuser:
    <<: *node
    command: [node, fuser, --source, occupancy, --pace, realtime, --follow, occupancy,
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: fuser }

  evaluator:
    <<: *node
    command: [node, evaluator, --pace, realtime, --follow, tracker, --follow, fuser,
              --out-dir, /var/lib/egovox/report,
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: evaluator }
    volumes: [reports:/var/lib/egovox]

  recorder:
    <<: *node
    command: [record, --out, /var/lib/egovox/run.mcap, --pace, realtime,
              --follow, tracker, --follow, fuser,
              --topics, "sensor/**", "gt/**", "pred/**", "scene/**",
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: recorder }
    volumes: [recordings:/var/lib/egovox]
    stop_grace_period: 30s

  viewer:
    <<: *node
    command: [view, --ws, 0.0.0.0:8765, --http, 0.0.0.0:8080,
              --zenoh-config, /etc/egovox/client.json5, --mode, client]
    environment: { <<: *env, EGOVOX_NODE: viewer }
    ports: ["127.0.0.1:8765:8765", "127.0.0.1:8080:8080"]

volumes:
  tracker-state:
  reports:
  recordings:
