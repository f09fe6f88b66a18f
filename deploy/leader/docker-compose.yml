# Leader site (next to the operator): the site's zenoh router and one container per service.
#
#   deploy/certs/make-dev-ca.sh                     (once; or install your own CA's certs)
#   docker compose -f deploy/leader/docker-compose.yml up -d
#
# Every service shares the router's network namespace (`network_mode: service:router`) and
# reaches it on tcp/127.0.0.1:7447 in client mode, exactly as on a plain host; only the
# inter-site TLS port (7448) and the VR page (8443) are published.


x-service: &service
  image: ${TELEOP_IMAGE:-teleop:dev}
  build:
    context: ../..
    dockerfile: deploy/Dockerfile
  network_mode: "service:router"
  depends_on:
    - router
  restart: unless-stopped
  init: true
  stop_grace_period: 10s
  environment:
    RUST_LOG: ${RUST_LOG:-info,zenoh=warn}
  volumes:
    - ./teleop.toml:/etc/teleop/teleop.toml:ro
    - leader-data:/var/lib/teleop

services:
  router:
    # The site's zenoh router is the services' own binary (`teleop router`): it carries the
    # fix of zenoh 1.10.2's TLS link (third_party/zenoh-link-tls) that the upstream zenohd
    # 1.10.2 image lacks (it loses queued messages across the inter-site link).
    image: ${TELEOP_IMAGE:-teleop:dev}
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    init: true
    # Root, as the upstream zenohd image ran: the router reads the site's private key, which
    # certs/make-dev-ca.sh writes with mode 600 for the host's user. To run it unprivileged,
    # `chown 10001 zenoh/certs/router.key` (the image's teleop user) and drop this line.
    user: "0:0"
    command: ["router", "--config", "/etc/zenoh/router.json5"]
    # Relative paths in router.json5 (certs/…) are relative to its folder.
    working_dir: /etc/zenoh
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
      - ./zenoh/certs:/etc/zenoh/certs:ro
    ports:
      - "7448:7448"   # inter-site link, TLS with mutual authentication
      - "8443:8443"   # VR page of the vr service (HTTPS)
    restart: unless-stopped

  monitor:
    <<: *service
    command: ["run", "monitor", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/monitor"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  devices:
    <<: *service
    command: ["run", "devices", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    # A real Virtuose needs the vendor library and the USB/network device mapped in, e.g.:
    # volumes: [ "/opt/haption:/opt/haption:ro" ]
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/devices"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  operator:
    <<: *service
    command: ["run", "operator", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/operator"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  haptics:
    <<: *service
    command: ["run", "haptics", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/haptics"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  vr:
    <<: *service
    command: ["run", "vr", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/vr"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

  recorder:
    <<: *service
    command: ["run", "recorder", "--site", "leader", "--config", "/etc/teleop/teleop.toml"]
    # Recordings land in the leader-data volume (recordings/ under /var/lib/teleop).
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "leader/recorder"]
      interval: 10s
      timeout: 8s
      retries: 3
      start_period: 15s

volumes:
  leader-data:
