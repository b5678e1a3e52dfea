"""A real uvicorn server SIGKILLed mid-stream keeps every decision and outcome it acknowledged."""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import numpy as np
from api_helpers import applicants, label

from simulator.server import spawn_server

REPO = Path(__file__).resolve().parents[2]


@contextmanager
def server(db_path: Path, log_path: Path) -> Iterator[tuple[object, str]]:
    """``python -m service.cli`` on a free port; yields (process, base URL) once /healthz is up."""
    default = (
        '{"name": "p", "algorithm": "plot", "features": 3, '
        '"params": {"steps": 5, "clone_steps": 10, "hidden": 8}}'
    )
    with spawn_server(
        f"sqlite:///{db_path}",
        ["--default-policy", default],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        cwd=REPO,
        log_path=log_path,
    ) as spawned:
        yield spawned.process, spawned.url


def test_sigkill_mid_stream_loses_nothing_acknowledged(tmp_path):
    db_path, log_path = tmp_path / "plot.db", tmp_path / "server.log"
    acked_decisions: dict[str, dict] = {}
    acked_outcomes: dict[str, bool] = {}
    enough = threading.Event()

    def stream(url: str) -> None:
        rng = np.random.default_rng(0)
        previous: list[tuple[str, bool]] = []
        with httpx.Client(base_url=url, timeout=10) as http:
            try:
                while True:
                    batch = applicants(rng, 4)
                    response = http.post("/v1/policies/p/decide", json={"applicants": batch})
                    assert response.status_code == 200, response.text
                    decisions = response.json()["decisions"]
                    acked_decisions.update({d["decision_id"]: d for d in decisions})
                    if previous:
                        response = http.post(
                            "/v1/feedback",
                            json={
                                "outcomes": [{"decision_id": d, "repaid": r} for d, r in previous]
                            },
                        )
                        assert response.status_code == 200, response.text
                        acked_outcomes.update(previous)
                    previous = [
                        (d["decision_id"], label(x))
                        for d, x in zip(decisions, batch, strict=True)
                        if d["accept"]
                    ]
                    if len(acked_decisions) >= 120:
                        enough.set()
            except httpx.TransportError:  # the server was killed: stop
                return

    with server(db_path, log_path) as (process, url):
        client = threading.Thread(target=stream, args=(url,))
        client.start()
        assert enough.wait(timeout=60), log_path.read_text()
        process.send_signal(signal.SIGKILL)  # while the client keeps sending
        client.join(timeout=60)
        assert not client.is_alive()
        assert process.wait(timeout=30) == -signal.SIGKILL

    assert len(acked_decisions) >= 120 and acked_outcomes
    with server(db_path, log_path) as (_, url), httpx.Client(base_url=url) as http:
        for decision_id, returned in acked_decisions.items():
            record = http.get(f"/v1/decisions/{decision_id}").json()
            assert {k: record[k] for k in returned if k != "decision_id"} == {
                k: v for k, v in returned.items() if k != "decision_id"
            }
        for decision_id, repaid in acked_outcomes.items():
            assert http.get(f"/v1/decisions/{decision_id}").json()["outcome"]["repaid"] == repaid
        stats = http.get("/v1/policies/p").json()["stats"]
        assert stats["decisions"] >= len(acked_decisions)
        assert stats["outcomes"] >= len(acked_outcomes)
        # and it goes on from the stored model: a version beyond every acknowledged one
        last = max(d["model_version"] for d in acked_decisions.values())
        response = http.post("/decide", json={"applicants": [[0.0, 0.0, 0.0]]})
        assert response.status_code == 200
        assert response.json()["decisions"][0]["model_version"] >= last + 1
        assert http.get("/readyz").status_code == 200
