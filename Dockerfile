# Territory: the game server and the browser client in one image.
#   docker build -t territory .
#   docker run -p 8080:8080 -v territory-data:/data territory

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin territory \
    && strip target/release/territory

FROM debian:bookworm-slim
# A numeric, unprivileged user that owns the data volume.
RUN groupadd --gid 10001 territory \
    && useradd --uid 10001 --gid 10001 --no-create-home --shell /usr/sbin/nologin territory \
    && mkdir -p /data \
    && chown 10001:10001 /data
COPY --from=build /src/target/release/territory /usr/local/bin/territory
COPY web /opt/territory/web
ENV TERRITORY_BIND=0.0.0.0:8080 \
    TERRITORY_DATA=/data \
    TERRITORY_WEB=/opt/territory/web \
    RUST_LOG=info
VOLUME ["/data"]
EXPOSE 8080
USER 10001:10001
HEALTHCHECK --interval=10s --timeout=5s --start-period=10s --retries=3 \
    CMD ["territory", "healthcheck", "--url", "http://127.0.0.1:8080/health"]
ENTRYPOINT ["territory"]
CMD ["serve"]
