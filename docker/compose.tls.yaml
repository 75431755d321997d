# The whole system on a secured bus: mutual TLS (over QUIC, UDP) on every
# link to the router, and access control by certificate (only the sim publishes
# observations, only the trainer weights, ...; docs/security.md).
#
#   mast certs --out certs --host router     # once: a CA and a key per identity
#   chown 10001 certs/*-key.pem              # the containers' user reads its key
#   docker compose -f compose.yaml -f docker/compose.tls.yaml up -d
#
# Each container gets the CA certificate and its own identity's certificate
# and key, nothing else: a compromised mapper cannot speak as the trainer.
# The router takes QUIC only, on UDP port 7447 (published next to
# compose.yaml's TCP one, on which nothing answers); a client on the host
# joins with
#   --connect quic/127.0.0.1:7447 --set bus.tls.ca=certs/ca.pem
#   --set bus.tls.certificate=certs/observer.pem
#   --set bus.tls.private_key=certs/observer-key.pem
#
# Variables: MAST_CERTS_DIR, the `mast certs` directory (default ./certs).
services:
  router:
    command: ["mast", "router", "--listen", "quic/0.0.0.0:7447", "--certs", "/etc/mast-certs"]
    ports:
      - "${MAST_ROUTER_PUBLISH:-127.0.0.1:7447}:7447/udp"
    # Healthy = a UDP socket bound to 7447 (state 07 in /proc/net/udp).
    healthcheck:
      test: ["CMD-SHELL", "grep -Eq '^ *[0-9]+: [0-9A-F]+:1D17 [0-9A-F]+:0000 07 ' /proc/net/udp /proc/net/udp6"]
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/router.pem:/etc/mast-certs/router.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/router-key.pem:/etc/mast-certs/router-key.pem:ro

  sim:
    environment: &tls
      MAST_BUS__CONNECT: '["quic/router:7447"]'
      MAST_BUS__TLS__CA: /etc/mast-certs/ca.pem
      MAST_BUS__TLS__CERTIFICATE: /etc/mast-certs/identity.pem
      MAST_BUS__TLS__PRIVATE_KEY: /etc/mast-certs/identity-key.pem
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/sim.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/sim-key.pem:/etc/mast-certs/identity-key.pem:ro

  mapper:
    environment: *tls
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/mapper.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/mapper-key.pem:/etc/mast-certs/identity-key.pem:ro

  policy:
    environment: *tls
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/policy.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/policy-key.pem:/etc/mast-certs/identity-key.pem:ro

  trainer:
    environment: *tls
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/trainer.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/trainer-key.pem:/etc/mast-certs/identity-key.pem:ro

  recorder:
    environment: *tls
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/recorder.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/recorder-key.pem:/etc/mast-certs/identity-key.pem:ro

  # The oracle acts in the policy's place, with the policy's identity.
  oracle:
    environment: *tls
    volumes:
      - ${MAST_CERTS_DIR:-./certs}/ca.pem:/etc/mast-certs/ca.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/policy.pem:/etc/mast-certs/identity.pem:ro
      - ${MAST_CERTS_DIR:-./certs}/policy-key.pem:/etc/mast-certs/identity-key.pem:ro
