# The vrgps binary in a Debian image (for deploy/compose.yaml). Built from the repository:
#   docker build -f deploy/Dockerfile -t vrgps .
FROM rust:1.95-bookworm AS build
RUN apt-get update && apt-get install -y --no-install-recommends \
      pkg-config libopencv-dev clang libclang-dev && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin vrgps \
 && cargo install s3s-fs --version 0.14.1 --features binary --locked --root /out

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends \
      libopencv-imgproc406 libopencv-imgcodecs406 libopencv-calib3d406 ca-certificates \
 && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/vrgps /usr/local/bin/vrgps
COPY --from=build /out/bin/s3s-fs /usr/local/bin/s3s-fs
USER 65534:65534
ENTRYPOINT ["/usr/local/bin/vrgps"]
