# A lab's hub in containers (docs/deploy.md): PostgreSQL for the catalog, an
# S3-compatible object store for episodes and datasets, and vrgps in the hub role.
#
#   cp deploy/hub.env.example deploy/hub.env   # then set the three secrets
#   docker compose -f deploy/compose.yaml up -d
#
# The store here is s3s-fs (the S3 API over a folder, the one the tests run against); a
# lab with several disks or hosts puts Garage or another S3 service there instead and
# changes only [store] endpoint. Rig servers reach PostgreSQL on 5432 and the store on
# 3900 (put TLS in front of both off a trusted segment: docs/deploy.md).
services:
  postgres:
    image: postgres:15-bookworm
    environment:
      POSTGRES_USER: vrgps
      POSTGRES_DB: vrgps
      POSTGRES_PASSWORD_FILE: /run/secrets/catalog_password
    secrets: [catalog_password]
    volumes: [catalog:/var/lib/postgresql/data]
    ports: ["5432:5432"]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "vrgps", "-d", "vrgps"]
      interval: 5s
      retries: 12
    restart: unless-stopped

  store:
    build: { context: .., dockerfile: deploy/Dockerfile }
    entrypoint: ["/bin/sh", "-c", "mkdir -p /data/vrgps-episodes && exec s3s-fs --host 0.0.0.0 --port 3900 --access-key \"$$AWS_ACCESS_KEY_ID\" --secret-key \"$$AWS_SECRET_ACCESS_KEY\" /data"]
    env_file: [hub.env]
    volumes: [episodes:/data]
    ports: ["3900:3900"]
    restart: unless-stopped

  hub:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["serve", "--config", "/etc/vrgps/hub.toml"]
    env_file: [hub.env]
    environment:
      VRGPS_LOG: info,zenoh=warn
    volumes:
      - ./hub-compose.toml:/etc/vrgps/hub.toml:ro
      - hub:/var/lib/vrgps
    ports: ["8080:8080"]
    depends_on:
      postgres: { condition: service_healthy }
      store: { condition: service_started }
    restart: unless-stopped

secrets:
  catalog_password:
    file: ./catalog-password

volumes:
  catalog: {}
  episodes: {}
  hub: {}
