# Three Territory nodes, one training worker and PostgreSQL behind one HAProxy front door.
#   docker compose -f deploy/compose.yaml up --build
# then open http://localhost:8080/. Each node tells its clients to open game sockets through
# http://localhost:8080/n/<node>/, which the proxy sends to that node (see haproxy.cfg).
# Set POSTGRES_PASSWORD in the environment or an .env file beside this one to change the
# database password; the default suits a laptop, not a server.

name: territory

# What the three nodes share. Each node sets TERRITORY_NODE and TERRITORY_PUBLIC_URL itself.
x-node-env: &node-env
  TERRITORY_DATABASE: postgres://territory:${POSTGRES_PASSWORD:-territory}@postgres:5432/territory
  TERRITORY_BIND: 0.0.0.0:8080
  # The proxy's fixed address below: its connections name the client in a PROXY protocol v2
  # header (haproxy.cfg's send-proxy-v2), so every per-address budget counts the client.
  TERRITORY_TRUSTED_PROXIES: 172.31.80.10/32
  RUST_LOG: ${RUST_LOG:-info}

x-node: &node
  # One image for nodes and worker; compose builds it once and tags it for the others.
  image: territory:local
  build:
    context: ..
    dockerfile: Dockerfile
  command: ["serve"]
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
  # The image's HEALTHCHECK (territory healthcheck on /health) applies as it is; a draining
  # node answers 503 there, and the proxy's check takes it out.
  # A stopping node drains for TERRITORY_DRAIN_SECS (20) and hands its games over, then exits
  # within 8 s: compose must wait longer than that before it kills it (its default is 10 s).
  stop_grace_period: 35s

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: territory
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-territory}
      POSTGRES_DB: territory
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U territory -d territory"]
      interval: 5s
      timeout: 5s
      retries: 10
      start_period: 10s
    restart: unless-stopped

  node1:
    <<: *node
    environment:
      <<: *node-env
      TERRITORY_NODE: node1
      TERRITORY_PUBLIC_URL: http://localhost:8080/n/node1

  node2:
    <<: *node
    environment:
      <<: *node-env
      TERRITORY_NODE: node2
      TERRITORY_PUBLIC_URL: http://localhost:8080/n/node2

  node3:
    <<: *node
    environment:
      <<: *node-env
      TERRITORY_NODE: node3
      TERRITORY_PUBLIC_URL: http://localhost:8080/n/node3

  # Runs training trials only; it serves /health and /metrics on TERRITORY_BIND, which keeps the
  # image's HEALTHCHECK meaningful, but no game traffic, so the proxy does not know it.
  worker:
    <<: *node
    command: ["worker"]
    environment:
      <<: *node-env
      TERRITORY_NODE: worker1

  proxy:
    image: haproxy:2.6
    # Fixed, so the nodes can trust this one address and nothing else on the network.
    networks:
      default:
        ipv4_address: 172.31.80.10
    volumes:
      - ./haproxy.cfg:/usr/local/etc/haproxy/haproxy.cfg:ro
    environment:
      PROXY_BIND: "*:8080"
      NODE1_ADDR: node1:8080
      NODE2_ADDR: node2:8080
      NODE3_ADDR: node3:8080
    ports:
      - "8080:8080"
    # Started once the nodes are up, so their names resolve at the first try; the config copes
    # with a node that comes or goes later.
    depends_on:
      node1:
        condition: service_started
      node2:
        condition: service_started
      node3:
        condition: service_started
    restart: unless-stopped

# The project's one network, with a subnet named so that the proxy's address is fixed (change
# both if 172.31.80.0/24 is taken on your machine).
networks:
  default:
    ipam:
      config:
        - subnet: 172.31.80.0/24

volumes:
  pgdata:
