# docker compose -f docker/compose.yaml up server              the server, SQLite on a volume
# docker compose -f docker/compose.yaml --profile postgres up   the server on PostgreSQL instead
# docker compose -f docker/compose.yaml run --rm replay         a one-shot replay against it
# Not exercised by CI (no Docker engine runs there).
services:
  server:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: plot-server
    ports: ["8000:8000"]
    volumes: ["plot-data:/data"]
    environment:
      PLOT_DATABASE_URL: sqlite:////data/plot.db

  postgres:
    profiles: [postgres]
    image: postgres:16
    environment: { POSTGRES_USER: plot, POSTGRES_PASSWORD: plot, POSTGRES_DB: plot }
    volumes: ["plot-pg:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U plot"]
      interval: 5s
      retries: 10

  server-postgres:
    profiles: [postgres]
    image: plot-server
    build: { context: .., dockerfile: docker/Dockerfile }
    ports: ["8001:8000"]
    environment:
      PLOT_DATABASE_URL: postgresql+psycopg://plot:plot@postgres:5432/plot
    depends_on:
      postgres: { condition: service_healthy }

  replay:
    profiles: [replay]
    image: plot-sim   # the server's image plus the [sim] extra (pandas, matplotlib, tqdm, httpx)
    build: { context: .., dockerfile: docker/Dockerfile, args: { EXTRAS: "postgres,sim" } }
    depends_on:
      server: { condition: service_healthy }
    environment:
      PLOT_DATA_DIR: /datasets
    volumes:
      - "../../shared/datasets:/datasets:ro"
      - "plot-runs:/runs"   # a named volume: the image's non-root user owns /runs
    command: >
      plot-sim --url http://server:8000 --dataset synthetic --policy plot,greedy
      --steps 300 --seeds 2 --out /runs

volumes:
  plot-data:
  plot-pg:
  plot-runs:
