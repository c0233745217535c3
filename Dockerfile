# Build: docker build -t tidal-torque .
# Serve: docker run -p 8080:8080 -v ttt-data:/data tidal-torque
# Token: docker run --rm -v ttt-data:/data tidal-torque token create --data /data alice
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
# curl only for the health check.
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --system --create-home --home-dir /data ttt
COPY --from=builder /src/target/release/ttt /usr/local/bin/ttt
USER ttt
WORKDIR /data
# The SQLite database and the uploaded snapshots.
VOLUME ["/data"]
EXPOSE 8080
# Over plain HTTP, or over TLS when serve is given --tls-cert/--tls-key (-k: only liveness is
# asked, of loopback, and the certificate is for the public name).
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || curl -fsSk https://127.0.0.1:8080/healthz || exit 1
# ttt serve drains requests and closes the database on SIGTERM (docker stop).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/ttt"]
CMD ["serve", "--bind", "0.0.0.0:8080", "--data", "/data"]
