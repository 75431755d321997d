# Access control on the router (docker/zenoh-acl.json5): only the sim may
# publish observations and episode results, only the trainer weights.
#
#   docker compose -f compose.yaml -f docker/compose.acl.yaml up -d
#
# The sim and the trainer get their Zenoh ids (docker/zenoh/*.json5) through
# bus.zenoh_config; the router loads the ACL with --zenoh-config.
services:
  router:
    command:
      - mast
      - router
      - --listen
      - tcp/0.0.0.0:7447
      - --zenoh-config
      - /etc/mast-zenoh/acl.json5
    volumes:
      - ./docker/zenoh-acl.json5:/etc/mast-zenoh/acl.json5:ro

  sim:
    environment:
      MAST_BUS__ZENOH_CONFIG: /etc/mast-zenoh/sim.json5
    volumes:
      - ./docker/zenoh/sim.json5:/etc/mast-zenoh/sim.json5:ro

  trainer:
    environment:
      MAST_BUS__ZENOH_CONFIG: /etc/mast-zenoh/trainer.json5
    volumes:
      - ./docker/zenoh/trainer.json5:/etc/mast-zenoh/trainer.json5:ro
