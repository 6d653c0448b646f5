# One image for every egovox node: the binary, the cpu EVL model and the demo recording.
# Build from the repository root:  docker build -f deploy/Dockerfile -t egovox .
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p egovox \
 && strip target/release/egovox

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --create-home --home-dir /var/lib/egovox egovox
COPY --from=build /src/target/release/egovox /usr/local/bin/egovox
# The layout the binary looks for relative to its working directory.
COPY models/evl-cpu.safetensors models/evl-cpu.tracker.json /opt/egovox/models/
COPY crates/evl/configs /opt/egovox/crates/evl/configs
COPY recordings/sim-demo.mcap /opt/egovox/recordings/
COPY deploy/config /etc/egovox
WORKDIR /opt/egovox
USER egovox
# Which node this container runs and where its router is: the healthcheck asks the router
# whether the node's liveliness token is up (a node declares it once its inputs are routed).
ENV EGOVOX_NODE=router \
    EGOVOX_ROUTER=tcp/router:7447 \
    EGOVOX_NAMESPACE=egovox
HEALTHCHECK --interval=10s --timeout=8s --start-period=60s --retries=3 \
  CMD egovox health "$EGOVOX_NODE" --mode client --connect "$EGOVOX_ROUTER" \
      --namespace "$EGOVOX_NAMESPACE" --timeout 5 || exit 1
ENTRYPOINT ["egovox"]
CMD ["--help"]
