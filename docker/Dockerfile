# The lending-decision server, CPU only. Build from the repository root:
#   docker build -f docker/Dockerfile -t plot-server .
# Not exercised by CI (no Docker engine runs there); kept small and plain on purpose.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1
WORKDIR /app

# CPU torch first, from PyTorch's CPU wheel index, so pip never pulls the CUDA build.
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

# The server's set only (pyproject.toml's core dependencies, plus the PostgreSQL driver): no
# pandas, matplotlib or tqdm. The simulator's package is copied because the project builds as one
# distribution; an image that also runs it (compose's `replay`) says EXTRAS=postgres,sim.
ARG EXTRAS=postgres
COPY pyproject.toml README.md ./
COPY service ./service
COPY simulator ./simulator
RUN pip install ".[${EXTRAS}]"

RUN useradd --create-home --uid 10001 plot && mkdir -p /data /runs && chown plot /data /runs
USER plot

ENV PLOT_DATABASE_URL=sqlite:////data/plot.db
VOLUME ["/data"]
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 \
    CMD python -c "import sys, urllib.request; sys.exit(urllib.request.urlopen('http://127.0.0.1:8000/healthz').status != 200)"

CMD ["plot-server", "--host", "0.0.0.0", "--port", "8000"]
