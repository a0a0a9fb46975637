# docker compose -f docker/compose.yaml up --build
#   phasedna on SQLite: the database lives in the named volume "phasedna-data" mounted at /data,
#   so it survives rebuilds and restarts.
# docker compose -f docker/compose.yaml --profile postgres up --build phasedna-pg
#   phasedna on PostgreSQL (official image, data in the volume "postgres-data"), port 8001.
#   The pgvector neighbour backend needs the vector extension in the server: use an image that
#   ships it (e.g. pgvector/pgvector:pg18) in place of postgres:18.
# To require an API key for writes, add to `environment`:
#   PHASEDNA_API_KEY: "<at least 16 random characters>"
name: phasedna

services:
  phasedna:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: phasedna:latest
    ports:
      - "127.0.0.1:8000:8000"
    environment:
      PHASEDNA_DATABASE_URL: "sqlite:////data/phasedna.db"
      PHASEDNA_HOST: "0.0.0.0"
      PHASEDNA_PORT: "8000"
      PHASEDNA_WORKERS: "2"
    volumes:
      - phasedna-data:/data
    restart: unless-stopped
    stop_grace_period: 30s

  postgres:
    image: postgres:18
    profiles: ["postgres"]
    environment:
      POSTGRES_USER: "phasedna"
      POSTGRES_PASSWORD: "phasedna"
      POSTGRES_DB: "phasedna"
    volumes:
      - postgres-data:/var/lib/postgresql
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U phasedna -d phasedna"]
      interval: 5s
      timeout: 5s
      retries: 12
    restart: unless-stopped

  phasedna-pg:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      args:
        EXTRAS: "postgres"
    image: phasedna:postgres
    profiles: ["postgres"]
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "127.0.0.1:8001:8000"
    environment:
      PHASEDNA_DATABASE_URL: "postgresql+psycopg://phasedna:phasedna@postgres:5432/phasedna"
      PHASEDNA_HOST: "0.0.0.0"
      PHASEDNA_PORT: "8000"
      PHASEDNA_WORKERS: "2"
    restart: unless-stopped
    stop_grace_period: 30s

volumes:
  phasedna-data:
  postgres-data:
