"""Replay a data set against the decision server over HTTP, as a lender's systems would.

    python -m simulator replay --url http://127.0.0.1:8000 --dataset adult --policy plot,greedy \
        --delay geometric:20 --steps 2000 --seeds 3 --out runs/replay
    plot-sim --spawn --dataset synthetic --policy plot,greedy       # starts its own server

Each replay creates a fresh policy on the server, sends every batch to its decide endpoint and
the outcomes of accepted applicants to the feedback endpoint after the simulated delay, and
computes what the in-process runner computes, into the same files.
"""

from __future__ import annotations

import contextlib
import math
import shlex
import sys
import tempfile
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from tqdm import tqdm

from service.policies import Decisions
from simulator.cli_args import parse_args
from simulator.protocol import run_episode
from simulator.report import write_report
from simulator.runs import (
    Args,
    collect,
    command_line,
    episode_of,
    load,
    plan,
    run_record,
    seed_everything,
)
from simulator.server import spawn_server

FEEDBACK_CHUNK = 5000  # outcomes per feedback request; the server's default cap is 10,000
# (history imports are chunked by the protocol, simulator.protocol.HISTORY_CHUNK, 5000 loans)


@dataclass
class ReplayArgs(Args):
    """Replay data sets against the lending-decision server over HTTP."""

    url: str = "http://127.0.0.1:8000"
    """base URL of a running server (ignored with --spawn)"""
    spawn: bool = False
    """start a local server on a temporary SQLite file for the replay, and stop it after"""
    api_key: str | None = None
    """bearer token, if the server has one configured"""
    out: str = "runs/replay"
    """output folder"""


class HttpClient:
    """The protocol's client side over the server's JSON API."""

    def __init__(self, http: httpx.Client, name: str):
        self.http, self.name = http, name

    @classmethod
    def create(
        cls,
        http: httpx.Client,
        algorithm: str,
        params: dict[str, Any],
        n_features: int,
        max_exploratory: int | None = None,
        name: str | None = None,
    ) -> HttpClient:
        """Create a fresh policy on the server and return a client bound to it."""
        name = name or f"replay-{algorithm}-{uuid.uuid4().hex[:8]}"
        # JSON has no infinity: the API spells an unbounded parameter (PLOT's radius) null
        params = {
            k: None if isinstance(v, float) and math.isinf(v) else v for k, v in params.items()
        }
        body: dict[str, Any] = {
            "name": name,
            "algorithm": algorithm,
            "params": params,
            "features": n_features,
        }
        if max_exploratory is not None:
            body["max_exploratory"] = max_exploratory
        _check(http.post("/v1/policies", json=body))
        return cls(http, name)

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        response = self.http.post(
            f"/v1/policies/{self.name}/decide", json={"applicants": X.tolist()}
        )
        decisions = _check(response).json()["decisions"]
        column = lambda key, kind: np.array([d[key] for d in decisions], dtype=kind)  # noqa: E731
        return [d["decision_id"] for d in decisions], Decisions(
            accept=column("accept", bool),
            p_base=column("p_base", float),
            p_decide=column("p_decide", float),
            exploratory=column("exploratory", bool),
            pseudo_labelled=column("pseudo_labelled", bool),
        )

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        """One POST /v1/policies/{name}/history with these loans (all or nothing)."""
        loans = [
            {"applicant": x, "repaid": bool(label)}
            for x, label in zip(X.tolist(), y.tolist(), strict=True)
        ]
        _check(self.http.post(f"/v1/policies/{self.name}/history", json={"loans": loans}))

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        outcomes = [
            {"decision_id": i, "repaid": bool(label)} for i, label in zip(ids, y, strict=True)
        ]
        for start in range(0, len(outcomes), FEEDBACK_CHUNK):
            chunk = outcomes[start : start + FEEDBACK_CHUNK]
            _check(self.http.post("/v1/feedback", json={"outcomes": chunk}))


def _check(response: httpx.Response) -> httpx.Response:
    if response.is_error:
        raise RuntimeError(
            f"{response.request.method} {response.request.url} -> "
            f"{response.status_code}: {response.text[:500]}"
        )
    return response


@contextlib.contextmanager
def spawned_server(api_key: str | None = None, timeout_s: float = 60) -> Iterator[str]:
    """A ``plot-server`` subprocess on a temporary SQLite file; yields its base URL."""
    with tempfile.TemporaryDirectory(prefix="plot-replay-") as folder:
        extra = ["--api-key", api_key] if api_key else []
        url = f"sqlite:///{Path(folder) / 'replay.db'}"
        with spawn_server(url, extra, timeout_s=timeout_s) as server:
            yield server.url


def replay(args: ReplayArgs, url: str) -> Iterator[dict[str, Any]]:
    """Every run of the grid, one after the other, each on a fresh server-side policy."""
    headers = {"Authorization": f"Bearer {args.api_key}"} if args.api_key else {}
    runs = plan(args)

    def records() -> Iterator[dict[str, Any]]:
        with httpx.Client(base_url=url, headers=headers, timeout=120) as http:
            for run in runs:
                seed_everything(run.seed)
                dataset = load(args, run.dataset)
                params = {"seed": run.seed, **run.params}
                client = HttpClient.create(
                    http, run.algorithm, params, dataset.n_features, args.max_exploratory
                )
                episode = episode_of(args, run.seed)
                with tqdm(
                    total=args.steps, desc=f"{run.dataset} {run.label} seed {run.seed}", leave=False
                ) as bar:
                    record = run_episode(
                        client, dataset, run.baseline, episode, on_batch=lambda _: bar.update()
                    )
                yield run_record(run, "http", record, server_policy=client.name)

    return records()


def main(argv: list[str] | None = None) -> list[dict[str, Any]] | None:
    """``plot-sim [replay] FLAGS`` and ``python -m simulator replay FLAGS``.

    Returns the records when given ``argv`` (scripts, tests); as the ``plot-sim`` console script
    (``argv`` None) it returns None, since a console script exits with what its function returns
    and a non-empty list would be exit status 1.
    """
    words = sys.argv[1:] if argv is None else argv
    if words[:1] == ["replay"]:  # plot-sim replay ...: the subcommand's spelling, accepted too
        words = words[1:]
    args = parse_args(ReplayArgs, words, prog="plot-sim")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(spawned_server(args.api_key)) if args.spawn else args.url
        if args.spawn:  # the live page of the server just started (docs/SERVICE.md)
            print(f"dashboard: {url}/dashboard", flush=True)
        n_runs = len(args.policies.split(",")) * len(args.datasets.split(",")) * args.seeds
        records = collect(replay(args, url), n_runs, out)
    command = (
        command_line("replay", words)
        if argv is not None
        else shlex.join(["plot-sim", *sys.argv[1:]])
    )
    write_report(records, out, "Replay over HTTP", command)
    print((out / "summary.md").read_text())
    return records if argv is not None else None
