"""Schemathesis against a live server: every route of the OpenAPI, no 5xx, answers as documented.

A real ``python -m service.cli`` (uvicorn) on a temporary SQLite file with an API key and a
default policy, fuzzed by Schemathesis's CLI (the schema's examples, the coverage phase's
boundary and negative cases, random fuzzing) with a fixed seed, so a failure replays. The checks: no
server error, every response's body matches its documented schema, every status is documented.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
from pathlib import Path

from simulator.server import spawn_server

REPO = Path(__file__).resolve().parents[2]
SEED = 20260101
# Per operation of the fuzzing phase; --max-time (170 s) bounds the run whatever the machine's
# load: 8,600 requests in 3 min with 2 shared cores under load 14 (about 1,000 in 12 s idle).
MAX_EXAMPLES = 8
DEFAULT_POLICY = (
    '{"name": "p", "algorithm": "plot", "features": 3, '
    '"params": {"steps": 5, "clone_steps": 10, "hidden": 8}}'
)
# The checks, in the config file rather than on the command line: these three and no other.
CONFIG = """\
[checks]
enabled = false
not_a_server_error.enabled = true
response_schema_conformance.enabled = true
status_code_conformance.enabled = true
"""


def test_schemathesis_finds_no_server_error_and_no_undocumented_answer(tmp_path):
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    har = tmp_path / "fuzz.har"
    with spawn_server(
        f"sqlite:///{tmp_path / 'plot.db'}",
        ["--api-key", "k", "--default-policy", DEFAULT_POLICY],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        cwd=REPO,
        log_path=tmp_path / "server.log",
    ) as server:
        command = [
            str(Path(sys.executable).with_name("schemathesis")),
            "--no-color",
            "--config-file",
            str(config),
            "run",
            f"{server.url}/openapi.json",
            "--header",
            "Authorization: Bearer k",
            "--max-examples",
            str(MAX_EXAMPLES),
            "--seed",
            str(SEED),
            "--workers",
            "1",
            # the stateful phase (sequences along the OpenAPI's links) runs until the time
            # budget whatever its settings (2 min here for 1,100 scenarios): left out
            "--phases",
            "examples,coverage,fuzzing",
            "--max-time",
            "170",
            "--generation-database",
            "none",
            "--report",
            "har",
            "--report-har-path",
            str(har),
        ]
        run = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=420)
        server_log = (tmp_path / "server.log").read_text()
    entries = json.loads(har.read_text())["log"]["entries"]
    statuses = collections.Counter(e["response"]["status"] for e in entries)
    operations = {(e["request"]["method"], e["request"]["url"].split("?")[0]) for e in entries}
    print(f"schemathesis made {len(entries)} requests; statuses {dict(sorted(statuses.items()))}")
    print("\n".join(line for line in run.stdout.splitlines() if "(in " in line))
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-2000:] + server_log[-3000:]
    assert len(entries) >= 1000
    assert not [s for s in statuses if s >= 500]
    assert "Traceback" not in server_log, server_log[-3000:]
    assert len(operations) > 15
