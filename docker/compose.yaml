# docker compose -f docker/compose.yaml up --build
# The database lives in the named volume "phasedna-data" mounted at /data, so it survives
# rebuilds and restarts. To require an API key for writes, add to `environment`:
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

volumes:
  phasedna-data:
