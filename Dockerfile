# The emoface image: `emoface serve` by default, `emoface batch` in a Job (deploy/).
#
#   docker build -t emoface:0.1.0 .
#   docker run --rm -p 8080:8080 emoface:0.1.0
#
# Stage 1 builds the release binary; stage 2 is that binary on distroless (glibc, libgcc, libstdc++,
# CA certificates; no shell, no package manager), run as the image's non-root user. The base images
# are build arguments so that a registry mirror can stand in for Docker Hub and gcr.io.
ARG BUILDER=docker.io/library/rust:1-slim-bookworm
ARG RUNTIME=gcr.io/distroless/cc-debian12:nonroot

FROM ${BUILDER} AS build
# tokenizers (through candle-transformers) compiles C++.
RUN apt-get update && apt-get install -y --no-install-recommends g++ && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p emoface-cli && install -D target/release/emoface /out/emoface

FROM ${RUNTIME}
COPY --from=build /out/emoface /usr/local/bin/emoface
# distroless' nonroot user (65532); numeric so that Kubernetes' runAsNonRoot can check it.
USER 65532:65532
EXPOSE 8080
ENTRYPOINT ["/usr/local/bin/emoface"]
CMD ["serve", "--addr", "0.0.0.0:8080"]
