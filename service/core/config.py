"""The server's settings: one pydantic-settings class, read from ``PLOT_*`` environment variables.

The command line (:mod:`service.cli`) overrides them; tests build a :class:`Settings` directly.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the server can be configured with.

    Every field is read from the environment variable of the same name in capitals with the
    prefix ``PLOT_``, e.g. ``PLOT_DATABASE_URL``, ``PLOT_API_KEY``.
    """

    model_config = SettingsConfigDict(env_prefix="PLOT_", extra="ignore")

    database_url: str = Field(
        "sqlite:///plot.db",
        description="Any SQLAlchemy URL; a SQLite file by default (WAL mode).",
    )
    api_key: str | None = Field(
        None, description="When set, every route but the health checks needs 'Bearer <key>'."
    )
    default_policy: str | None = Field(
        None,
        description=(
            "JSON of a policy creation body, e.g. "
            '\'{"name":"default","algorithm":"plot","features":8}\': created at start-up if '
            "missing and served by POST /decide and POST /feedback."
        ),
    )
    max_batch: int = Field(1024, ge=1, description="Most applicants in one decide request.")
    max_body_bytes: int = Field(8 * 1024 * 1024, ge=1, description="Largest request body (413).")
    max_outcomes_per_request: int = Field(10_000, ge=1, description="Most outcomes per feedback.")
    # Cost bounds of a policy at creation (service.params.training_work / checkpoint_numbers):
    # 2e10 work units are about 0.8 s of training per decide on the 2-core development machine
    # (4.1e-11 s per unit measured there), so that one decide stays under about 1 s.
    max_training_work: float = Field(
        2e10,
        gt=0,
        description="Most estimated training work per decide: Adam steps x (features x hidden "
        "x (batch_size + 25) + 1e6); a policy over it is refused at creation (422).",
    )
    max_checkpoint_params: int = Field(
        1_000_000,
        ge=1,
        description="Most numbers in a policy's checkpoint (network weights and UCB design); a "
        "policy over it is refused at creation (422).",
    )
    # Tiny matmuls (d x 40) are slower multi-threaded: the thread pool costs more than it saves.
    torch_threads: int = Field(1, ge=1, description="torch.set_num_threads at start-up.")
    sqlite_synchronous: Literal["OFF", "NORMAL", "FULL", "EXTRA"] = Field(
        "FULL", description="SQLite PRAGMA synchronous: FULL makes every commit durable."
    )
    log_level: str = Field("INFO", description="Python logging level of the 'service' loggers.")
    max_live_policies: int = Field(
        256,
        ge=1,
        le=100_000,
        description="Most policies kept in memory per process (least recently used evicted).",
    )
    # The routes that train run in a thread pool; each request there holds at most two database
    # connections at once (its policy's lock and one transaction), so the connection pool is
    # sized from it: 2 x threads (+ a few for the async routes).
    threads: int = Field(
        40, ge=1, le=1000, description="Worker threads per process for the sync routes."
    )
    workers: int = Field(
        1, ge=1, le=64, description="Server processes (plot-server; uvicorn --workers)."
    )
    host: str = Field("127.0.0.1", description="Interface uvicorn binds (plot-server).")
    port: int = Field(8000, ge=0, le=65535, description="Port uvicorn listens on (plot-server).")
