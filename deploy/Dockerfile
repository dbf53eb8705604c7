# scc-loc's `sccloc` on Debian with Mesa's Vulkan drivers (lavapipe on CPU-only nodes; a node's
# own Vulkan driver, e.g. NVIDIA's container toolkit, takes precedence when mounted).
#   docker build -f deploy/Dockerfile --build-arg GIT_COMMIT=$(git rev-parse --short=12 HEAD) -t scc-loc .
#   docker run --rm -v /data:/data -v /out:/out scc-loc eval --root /data --region R --out /out/run
FROM rust:1-bookworm AS build
# .git is not in the build context (.dockerignore): the commit comes in as an argument, which
# build.rs records as the binary's SCCLOC_GIT_COMMIT (summary.json's run.git_commit).
ARG GIT_COMMIT=
ENV SCCLOC_GIT_COMMIT=${GIT_COMMIT}
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin sccloc

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/sccloc /usr/local/bin/sccloc
# The shipped demo scene, for a smoke test: docker run --rm scc-loc demo --root /opt/scc-loc/demo/scene --out /tmp/demo
COPY --from=build /src/demo /opt/scc-loc/demo
# Mesa warns about an unset runtime directory; a compute-only program needs none.
ENV XDG_RUNTIME_DIR=/tmp
ENTRYPOINT ["sccloc"]
