# The `teleop` binary in a small runtime image, run as an unprivileged user.
#
#   docker build -f deploy/Dockerfile -t teleop:dev .          (from the repository root)
#
# One image for every service of both sites: the compose files pick the service with
# `teleop run <service> --site <site>`.

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p teleop --bin teleop \
 && install -D -m 0755 target/release/teleop /out/teleop

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --user-group --home-dir /var/lib/teleop --create-home teleop
COPY --from=build /out/teleop /usr/local/bin/teleop
# The robot description: the twin and the VR bridge look for it in the source tree's place
# when no path is configured.
COPY --from=build /src/urdf /src/urdf
USER teleop:teleop
WORKDIR /var/lib/teleop
ENTRYPOINT ["/usr/local/bin/teleop"]
CMD ["--help"]
