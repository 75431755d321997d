# A worker host of a multi-host deployment (docs/scaling.md), over
# compose.yaml: this host's own router, linked to the trainer host's, and
# sims, mappers and policies that are its clients and say they run on one
# host (MAST_HOST), so that each sim's envs go to the mappers and policies
# beside it and its images cross the network only to the trainer.
#
# On the trainer host (its router on the LAN):
#   MAST_ROUTER_PUBLISH=0.0.0.0:7447 docker compose up -d router trainer recorder
# On each worker host:
#   MAST_TRAINER_ROUTER=tcp/10.0.0.1:7447 MAST_HOST=$(hostname) \
#     docker compose -f compose.yaml -f docker/compose.worker.yaml \
#     up -d --scale sim=2 router sim mapper policy
#
# Every host runs with the same MAST_* settings (the same .env file): a
# replica whose camera, map, variant or run id disagrees is refused
# (docs/protocol.md, "Agreement").
#   MAST_TRAINER_ROUTER  the trainer host's router, e.g. tcp/10.0.0.1:7447
#   MAST_HOST            this host's name on the bus (default worker)

x-worker: &worker
  environment:
    MAST_BUS__HOST: ${MAST_HOST:-worker}

services:
  router:
    command: ["mast", "router", "--listen", "tcp/0.0.0.0:7447", "--connect", "${MAST_TRAINER_ROUTER:?the trainer host's router, e.g. tcp/10.0.0.1:7447}"]
  sim:
    <<: *worker
  mapper:
    <<: *worker
  policy:
    <<: *worker
