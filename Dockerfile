# Build: docker build -t tidal-torque .   Run: docker run --rm tidal-torque demo --dir /data/demo
FROM rust:1-bookworm AS chef
RUN cargo install cargo-chef --locked
WORKDIR /src

FROM chef AS planner
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS builder
COPY --from=planner /src/recipe.json recipe.json
# Dependencies are built in their own layer and cached until Cargo.lock changes.
RUN cargo chef cook --release --recipe-path recipe.json
COPY . .
RUN cargo build --release --locked --bin ttt

FROM debian:bookworm-slim
RUN useradd --system --create-home --home-dir /data ttt
COPY --from=builder /src/target/release/ttt /usr/local/bin/ttt
USER ttt
WORKDIR /data
# ttt exits cleanly on SIGTERM (docker stop).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/ttt"]
CMD ["demo", "--dir", "/data/demo-universe"]
