# Follower site (next to the robot): the site's zenoh router, which connects to the leader's
# over TLS, and one container per service.
#
#   deploy/certs/make-dev-ca.sh                     (once; or install your own CA's certs)
#   LEADER_ADDR=<leader host IP> docker compose -f deploy/follower/docker-compose.yml --profile twin up -d
#   LEADER_ADDR=<leader host IP> docker compose -f deploy/follower/docker-compose.yml --profile robot up -d
#
# Profiles: `twin` runs the digital twin (physics, UR controller, Allegro and XELA emulation)
# with arm control, hand control, the tactile driver and the contact detector against it;
# `robot` runs arm control against the real UR5 (`[follower.arm.driver] host` in
# teleop.toml). The monitor, echo and GP services run in both.
#
# Every service shares the router's network namespace and reaches it on tcp/127.0.0.1:7447
# in client mode, as on a plain host. Nothing is published: the router dials out.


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
    - ./teleop-twin.toml:/etc/teleop/teleop-twin.toml:ro
    - follower-data:/var/lib/teleop

x-health: &health
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 20s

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
    # The leader router's address; the name `leader-router` is in its certificate.
    command: ["router", "--config", "/etc/zenoh/router.json5", "--connect", "tls/leader-router:7448"]
    extra_hosts:
      - "leader-router:${LEADER_ADDR:?set LEADER_ADDR to the leader host's address}"
    working_dir: /etc/zenoh
    volumes:
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
      - ./zenoh/certs:/etc/zenoh/certs:ro
    restart: unless-stopped

  monitor:
    <<: *service
    command: ["run", "monitor", "--site", "follower", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/monitor"]

  echo:
    <<: *service
    command: ["run", "echo", "--site", "follower", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/echo"]

  gp:
    <<: *service
    command: ["run", "gp", "--site", "follower", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/gp"]

  recorder:
    <<: *service
    command: ["run", "recorder", "--site", "follower", "--config", "/etc/teleop/teleop.toml"]
    stop_grace_period: 30s
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/recorder"]

  # ---- real hardware ----
  arm:
    <<: *service
    profiles: ["robot"]
    command: ["run", "arm", "--site", "follower", "--config", "/etc/teleop/teleop.toml"]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/arm"]

  # ---- digital twin instead of hardware ----
  twin:
    <<: *service
    profiles: ["twin"]
    command: ["run", "twin", "--site", "follower", "--config", "/etc/teleop/teleop-twin.toml"]
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/twin"]

  arm-twin:
    <<: *service
    profiles: ["twin"]
    command: ["run", "arm", "--site", "follower", "--config", "/etc/teleop/teleop-twin.toml"]
    depends_on:
      - router
      - twin
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/arm"]

  # The twin's hand: hand control on its Allegro CAN emulation, the tactile driver on its XELA
  # server (both on the shared loopback), and the contact detector for the GP.
  hand-twin:
    <<: *service
    profiles: ["twin"]
    command: ["run", "hand", "--site", "follower", "--config", "/etc/teleop/teleop-twin.toml"]
    depends_on:
      - router
      - twin
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/hand"]

  tactile-twin:
    <<: *service
    profiles: ["twin"]
    command: ["run", "tactile", "--site", "follower", "--config", "/etc/teleop/teleop-twin.toml"]
    depends_on:
      - router
      - twin
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/tactile"]

  contacts-twin:
    <<: *service
    profiles: ["twin"]
    command: ["run", "contacts", "--site", "follower", "--config", "/etc/teleop/teleop-twin.toml"]
    depends_on:
      - router
    healthcheck:
      <<: *health
      test: ["CMD", "teleop", "alive", "--mode", "client", "-e", "tcp/127.0.0.1:7447", "follower/contacts"]

volumes:
  follower-data:
