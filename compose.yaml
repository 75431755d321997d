# MaAST as containers: a Zenoh router and one container per service, every
# service a Zenoh *client* of the router (no multicast, no host network).
# Works with `docker compose` (v2) and `docker-compose` 1.29. See
# docs/compose.md.
#
#   docker/build                                   # the images, from the host's release build
#   docker compose up -d                           # router, sim, mapper, policy, trainer, recorder
#   docker compose logs -f sim                     # episodes as they end
#   docker compose stop policy && docker compose up -d oracle   # swap the agent
#   docker compose down -v
#
# Settings: the TOML file configs/$MAST_CONFIG_FILE (default tiny.toml),
# mounted read-only, then the MAST_* variables below (they win over the
# file, see docs/configuration.md). Variables read from the environment or
# a .env file:
#   MAST_CONFIG_FILE   a file in configs/ (default tiny.toml)
#   MAST_CONFIG_DIR    the directory mounted as /etc/mast instead of configs/
#   MAST_RUN_ID        run id of every service (default compose)
#   MAST_ENVS          parallel envs of the sim and the trainer (default 4)
#   MAST_IMAGE_SIZE    camera side, pixels; 64 = the cpu preset (default 64)
#   MAST_VARIANT       policy/trainer variant (default mast)
#   MAST_STEPS         the trainer's budget, env steps (default 20000)
#   MAST_ROUTER_PUBLISH  host address:port the router's 7447 is published on
#                      (default 127.0.0.1:7447; "127.0.0.1:" picks a free port)
#   MAST_RECORD_TOPICS what the recorder records, e.g. '["mast/sim/*/episode"]'
#                      (default [] = everything)
#   MAST_TELEMETRY_SINK  off | connect | save (default off): Rerun telemetry
#   MAST_TELEMETRY_URL   viewer for connect (default: a viewer on the host,
#                      rerun+http://host.docker.internal:9876/proxy)
#   MAST_IMAGE, MAST_TRAINER_IMAGE  images (default mast:local, mast-trainer:local)

x-mast: &mast
  image: ${MAST_IMAGE:-mast:local}
  init: true
  restart: unless-stopped
  stop_grace_period: 15s
  depends_on:
    router:
      condition: service_healthy
  volumes:
    - ${MAST_CONFIG_DIR:-./configs}:/etc/mast:ro
    - checkpoints:/data/checkpoints
    - recordings:/data/recordings
    - rrd:/data/rrd
  extra_hosts:
    - "host.docker.internal:host-gateway"
  environment:
    MAST_CONFIG: /etc/mast/${MAST_CONFIG_FILE:-tiny.toml}
    RUST_LOG: ${RUST_LOG:-info}
    # Join the router as a client: one TCP link, nothing else listened on.
    MAST_BUS__MODE: client
    MAST_BUS__CONNECT: '["tcp/router:7447"]'
    MAST_BUS__LISTEN: '[]'
    MAST_RUN_ID: ${MAST_RUN_ID:-compose}
    # What the sim, mapper, policy and trainer must agree on (as `mast
    # train` sets them): envs, the cpu preset's 64 px images and 8x8 map.
    MAST_SIM__NUM_ENVS: ${MAST_ENVS:-4}
    MAST_SIM__CAMERA__WIDTH: ${MAST_IMAGE_SIZE:-64}
    MAST_SIM__CAMERA__HEIGHT: ${MAST_IMAGE_SIZE:-64}
    MAST_MAPPER__RADIUS: 4
    MAST_POLICY__VARIANT: ${MAST_VARIANT:-mast}
    MAST_TRAINER__VARIANT: ${MAST_VARIANT:-mast}
    MAST_TRAINER__ENVS: ${MAST_ENVS:-4}
    MAST_TRAINER__TOTAL_STEPS: ${MAST_STEPS:-20000}
    MAST_TRAINER__OUT_DIR: /data/checkpoints/${MAST_RUN_ID:-compose}
    # Rerun: off, or stream to a viewer on the host, or .rrd files in /data/rrd.
    MAST_TELEMETRY__SINK: ${MAST_TELEMETRY_SINK:-off}
    MAST_TELEMETRY__URL: ${MAST_TELEMETRY_URL:-rerun+http://host.docker.internal:9876/proxy}
    MAST_TELEMETRY__SAVE_DIR: /data/rrd
    # What the recorder records (key expressions; [] = everything).
    MAST_RECORDER__TOPICS: ${MAST_RECORD_TOPICS:-[]}

# Healthy = the service's status heartbeat arrives (`mast health NAME`,
# which joins the router as a client; see src/health.rs). Each service
# names itself; the sim, mapper and policy, which may be scaled
# (`--scale sim=3`), check the heartbeat of their own container
# (`--this-host`: its host name).
x-health: &health
  interval: 10s
  timeout: 8s
  retries: 3
  start_period: 20s

services:
  router:
    image: ${MAST_IMAGE:-mast:local}
    init: true
    restart: unless-stopped
    command: ["mast", "router", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    ports:
      - "${MAST_ROUTER_PUBLISH:-127.0.0.1:7447}:7447"
    # Healthy = listening on 7447 (state 0A in /proc/net/tcp). Reading the
    # socket table opens no Zenoh link, so the router logs nothing for it.
    healthcheck:
      test: ["CMD-SHELL", "grep -Eq '^ *[0-9]+: [0-9A-F]+:1D17 [0-9A-F]+:0000 0A ' /proc/net/tcp /proc/net/tcp6"]
      interval: 2s
      timeout: 2s
      retries: 15
      start_period: 1s

  sim:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "sim", "--this-host", "--timeout-ms", "5000"]
    command: ["mast-sim"]

  mapper:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "mapper", "--this-host", "--timeout-ms", "5000"]
    command: ["mast-mapper"]

  policy:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "policy", "--this-host", "--timeout-ms", "5000"]
    command: ["mast-policy"]

  trainer:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "trainer", "--timeout-ms", "5000"]
    image: ${MAST_TRAINER_IMAGE:-mast-trainer:local}
    command: ["mast-trainer"]
    # Done at its budget (exit 0): stays down; restarted only after a failure.
    restart: on-failure

  # Records the bus (everything: about 1.4 MB/s while training 4 envs of
  # 64 px; narrow it with MAST_RECORD_TOPICS), one file per start so that a
  # restart never overwrites a recording.
  recorder:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "recorder", "--timeout-ms", "5000"]
    command: ["bash", "-c", "exec mast record --out /data/recordings/$${MAST_RUN_ID}-$$(date -u +%Y%m%dT%H%M%SZ).mcap"]

  # The geodesic oracle in the policy's place:
  #   docker compose stop policy && docker compose up -d oracle
  oracle:
    <<: *mast
    healthcheck:
      <<: *health
      test: ["CMD", "mast", "health", "oracle", "--timeout-ms", "5000"]
    command: ["mast", "oracle"]
    profiles: ["oracle"]

  # A Rerun viewer in a container (docker/build --viewer): open
  # http://localhost:9090 and run the services with MAST_TELEMETRY_SINK=connect
  # MAST_TELEMETRY_URL=rerun+http://viewer:9876/proxy.
  viewer:
    image: ${MAST_VIEWER_IMAGE:-mast-viewer:local}
    init: true
    restart: unless-stopped
    profiles: ["viewer"]
    command: ["rerun", "--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
    ports:
      - "127.0.0.1:9090:9090"
      - "127.0.0.1:9876:9876"

volumes:
  checkpoints:
  recordings:
  rrd:
