# The MaAST services' images, from binaries built on the host
# (`cargo build --release --workspace`) and the run-time libraries staged
# next to them by docker/stage. Build with docker/build; by hand:
#
#   docker/stage /tmp/mast-context
#   docker build -f docker/Dockerfile --build-arg BASE=debian:bookworm-slim \
#       --target services -t mast:local /tmp/mast-context
#   docker build -f docker/Dockerfile --build-arg BASE=debian:bookworm-slim \
#       --target trainer -t mast-trainer:local /tmp/mast-context
#
# BASE is any glibc >= 2.36 distribution with libstdc++ (the binaries are
# built on Debian bookworm): debian:bookworm-slim where a registry is
# reachable, or mast-base:bookworm, made without one by docker/base-image.
#
# Two targets, one set of layers: `services` (router, sim, mapper, policy,
# oracle, recorder: everything but the trainer, with ONNX Runtime) and
# `trainer` (the same plus libtorch, about 430 MB, which nothing else needs).
# A third, `viewer`, holds only Rerun's viewer (docker/build --viewer).
# The command is chosen per compose service: `mast router`, `mast-sim`, ...
ARG BASE=debian:bookworm-slim

FROM ${BASE} AS services
# A fixed uid so that bind-mounted data directories can be chowned to it.
RUN groupadd --gid 10001 mast \
 && useradd --uid 10001 --gid mast --no-create-home --home-dir /data --shell /bin/bash mast \
 && mkdir -p /data/checkpoints /data/recordings /data/rrd \
 && chown -R mast:mast /data
COPY lib/ort/ /opt/mast/lib/ort/
COPY bin/mast bin/mast-sim bin/mast-mapper bin/mast-policy /opt/mast/bin/
ENV PATH=/opt/mast/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    ORT_DYLIB_PATH=/opt/mast/lib/ort/libonnxruntime.so \
    RUST_LOG=info
USER mast
WORKDIR /data
VOLUME ["/data/checkpoints", "/data/recordings", "/data/rrd"]
CMD ["mast", "--help"]

FROM services AS trainer
USER root
COPY lib/torch/ /opt/mast/lib/torch/
COPY bin/mast-trainer /opt/mast/bin/
# libtorch_cpu.so finds libc10, libgomp, libcudart and libcupti here.
ENV LD_LIBRARY_PATH=/opt/mast/lib/torch
USER mast
CMD ["mast-trainer", "--help"]

# Rerun's viewer, serving the web viewer on 9090 and the gRPC proxy the
# services stream to on 9876 (compose's `viewer` profile).
FROM ${BASE} AS viewer
RUN groupadd --gid 10001 mast \
 && useradd --uid 10001 --gid mast --create-home --shell /bin/bash mast
COPY bin/rerun /opt/mast/bin/rerun
ENV PATH=/opt/mast/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
USER mast
WORKDIR /home/mast
# No usage data from a container.
RUN rerun analytics disable >/dev/null
EXPOSE 9090 9876
CMD ["rerun", "--serve-web", "--bind", "0.0.0.0", "--port", "9876", "--web-viewer-port", "9090"]
