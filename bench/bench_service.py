"""The decision service end to end: decide latency over HTTP beside the policy step, and feedback
throughput, on a real uvicorn subprocess and a real SQLite file.

    PLOT_DATA_DIR=../shared/datasets python bench/bench_service.py
    python bench/bench_service.py --quick     # a smoke run: one small cell, numbers meaningless

Decide: for each labelled-buffer size n and each SQLite ``PRAGMA synchronous`` mode, a fresh
database gets a PLOT policy (d = 108, Adult's width) and n labelled rows, loaded through the store
before the server starts (the server rebuilds its buffer from them, as after a restart). Then
``--repeats`` POST /v1/policies/{name}/decide calls with 32 applicants each (after 3 warm-ups)
are timed on the client, each followed by ``PLOT.decide`` on the same batch in this process (same
rows and batches, so the same decisions), so both sides see the same load on the machine.
overhead = (HTTP p50 - step p50) / step p50; the target is <= 15%. Beside it, the median over
batches of HTTP minus step for the same batch: the service's own cost per decide, in ms. A last
cell per mode does the same with a greedy policy that trains nothing (``steps = 0``, 1,000
labelled rows): a lower bound of the service's cost per decide (a policy with a larger
checkpoint or more rejects to explain costs it more), and so of the step for which a 15%
overhead is reachable at all.

PLOT runs with epsilon = 1.0 on both sides, not the default 0.1: the clone is trained only when
some coin-selected applicant is a base reject, so with epsilon = 0.1 some batches train it and
some do not, and the step time jumps from batch to batch. With epsilon = 1 every batch with a
base reject (nearly all of them) trains it: the worst case, and a stable one to compare.

Feedback: on a fresh database, a greedy policy with an empty buffer accepts every applicant, so
``--feedback-batches`` decides of 500 make that many pending loans; their outcomes are then sent
in batches of 500 through POST /v1/feedback and outcomes/s = outcomes / total time (target
>= 5,000/s).

Features are Adult's rows when PLOT_DATA_DIR holds it, else Gaussian noise of the same width.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sqlite3
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch

from service.db.migrate import upgrade_to_head
from service.db.session import create_db_engine
from service.db.store import Store
from service.domain import PolicySpec
from service.engine import DecisionEngine
from service.policies import make_policy
from simulator.server import spawn_server

REPO = Path(__file__).resolve().parents[1]
N_FEATURES = 108  # Adult's encoded width
BATCH = 32
WARMUP = 3
FEEDBACK_BATCH = 500
TORCH_THREADS = 1  # the server's default (PLOT_TORCH_THREADS)
PLOT_PARAMS: dict[str, Any] = {"epsilon": 1.0, "seed": 0}  # default params otherwise
# A policy that trains nothing (greedy, no Adam step): its decide over HTTP is the service's
# fixed cost, whatever the step; at FLOOR_ROWS labelled rows
FLOOR_POLICY: tuple[str, dict[str, Any]] = ("greedy", {"steps": 0, "seed": 0})
FLOOR_ROWS = 1_000
SYNCHRONOUS_MODES = ("OFF", "NORMAL", "FULL", "EXTRA")
START_TIMEOUT_S = 120.0
HTTP_TIMEOUT_S = 300.0


@dataclass(frozen=True)
class Data:
    X: np.ndarray
    y: np.ndarray
    source: str


@dataclass(frozen=True)
class Timings:
    """Milliseconds per timed call, and what each call decided."""

    ms: list[float]
    clone_trained: int  # timed batches in which the clone was trained (a pseudo-labelled point)
    accepts: list[list[bool]]  # per call, warm-ups included

    @property
    def p50(self) -> float:
        return float(np.percentile(self.ms, 50))

    @property
    def p99(self) -> float:
        return float(np.percentile(self.ms, 99))


@dataclass(frozen=True)
class LatencyRow:
    synchronous: str
    n_labelled: int
    http: Timings
    step: Timings
    algorithm: str = "plot"
    floor: bool = False  # the policy that trains nothing: no overhead or clone to speak of

    @property
    def overhead(self) -> float:
        return (self.http.p50 - self.step.p50) / self.step.p50

    @property
    def paired_extra_ms(self) -> float:
        """Median over batches of (HTTP - step) for the same batch, back to back."""
        return float(np.median(np.subtract(self.http.ms, self.step.ms)))


@dataclass(frozen=True)
class FeedbackRow:
    synchronous: str
    outcomes: int
    seconds: float

    @property
    def per_second(self) -> float:
        return self.outcomes / self.seconds


def progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# -- data --------------------------------------------------------------------------------------
def load_data() -> Data:
    """Adult's rows when PLOT_DATA_DIR has them, else Gaussian noise of width 108."""
    try:
        from simulator.datasets import load_dataset

        adult = load_dataset("adult")
        return Data(adult.X, adult.y, "adult")
    except FileNotFoundError:
        rng = np.random.default_rng(0)
        X = rng.standard_normal((48_842, N_FEATURES)).astype(np.float32)
        return Data(X, rng.integers(0, 2, len(X)), "gaussian noise")


def draw_cell(data: Data, n: int, calls: int) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """n labelled rows (with replacement: 60k > Adult's 48,842) and ``calls`` batches of 32."""
    rng = np.random.default_rng(n)
    rows = rng.integers(0, len(data.X), size=n)
    batches = [data.X[rng.integers(0, len(data.X), size=BATCH)] for _ in range(calls)]
    return data.X[rows], data.y[rows].astype(np.float32), batches


# -- the server --------------------------------------------------------------------------------
def sqlite_url(db_path: Path) -> str:
    return f"sqlite:///{db_path}"


def prepare_database(
    db_path: Path,
    synchronous: str,
    X: np.ndarray,
    y: np.ndarray,
    algorithm: str = "plot",
    params: dict[str, Any] | None = None,
) -> str:
    """Create the schema, a policy (PLOT by default) and its n labelled rows, in process;
    returns its name."""
    name, params = f"{algorithm}-bench", PLOT_PARAMS if params is None else params
    db = create_db_engine(sqlite_url(db_path), synchronous)
    try:
        upgrade_to_head(db)
        store = Store(db)
        record = DecisionEngine(store).create_policy(
            PolicySpec(name, algorithm, dict(params), features=N_FEATURES)
        )
        store.bulk_insert_labelled(record.id, X, y)
    finally:
        db.dispose()
    return name


@contextmanager
def running_server(db_path: Path, synchronous: str) -> Iterator[str]:
    """``python -m service.cli`` on a free port; yields its base URL once /healthz answers."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PLOT_")}
    env.update(
        PYTHONPATH=str(REPO),
        PLOT_SQLITE_SYNCHRONOUS=synchronous,
        PLOT_TORCH_THREADS=str(TORCH_THREADS),
    )
    log_path = db_path.with_suffix(".log")
    with spawn_server(
        sqlite_url(db_path), env=env, cwd=REPO, log_path=log_path, timeout_s=START_TIMEOUT_S
    ) as server:
        yield server.url


def post(client: httpx.Client, path: str, body: bytes) -> httpx.Response:
    """POST a pre-encoded JSON body (encoding is the client's cost, not the service's)."""
    return client.post(path, content=body, headers={"content-type": "application/json"})


def checked(response: httpx.Response, status: int = 200) -> dict[str, Any]:
    if response.status_code != status:
        raise RuntimeError(f"{response.request.url}: {response.status_code} {response.text}")
    return response.json()


def decide_body(batch: np.ndarray) -> bytes:
    return json.dumps({"applicants": batch.tolist()}).encode()


# -- decide latency ----------------------------------------------------------------------------
def time_decides(
    url: str,
    name: str,
    X: np.ndarray,
    y: np.ndarray,
    batches: list[np.ndarray],
    algorithm: str,
    params: dict[str, Any],
) -> tuple[Timings, Timings]:
    """Each batch POSTed to decide on one keep-alive client, then given to the same policy's
    ``decide`` in this process (same parameters, rows and batches as the server's policy), in
    turn: the two sides see the same load on the machine, batch by batch. The first WARMUP are
    not timed."""
    path = f"/v1/policies/{name}/decide"
    bodies = [decide_body(batch) for batch in batches]
    policy = make_policy(algorithm, N_FEATURES, **params)
    policy.learn(X, y)
    http, step = _Timer(), _Timer()
    with httpx.Client(base_url=url, timeout=HTTP_TIMEOUT_S) as client:
        checked(client.get("/readyz"))  # loads the policy and its buffer before the clock
        for i, (body, batch) in enumerate(zip(bodies, batches, strict=True)):
            started = time.perf_counter()
            response = post(client, path, body)
            elapsed = (time.perf_counter() - started) * 1000
            decisions = checked(response)["decisions"]
            http.add(i, elapsed, [d["accept"] for d in decisions],
                     any(d["pseudo_labelled"] for d in decisions))  # fmt: skip
            started = time.perf_counter()
            decided = policy.decide(batch)
            elapsed = (time.perf_counter() - started) * 1000
            step.add(i, elapsed, decided.accept.tolist(), bool(decided.pseudo_labelled.any()))
    return http.timings(), step.timings()


class _Timer:
    """Collects one side's calls: times after the warm-ups, every call's accepts."""

    def __init__(self) -> None:
        self.ms: list[float] = []
        self.trained = 0
        self.accepts: list[list[bool]] = []

    def add(self, i: int, ms: float, accepts: list[bool], trained: bool) -> None:
        self.accepts.append(accepts)
        if i >= WARMUP:
            self.ms.append(ms)
            self.trained += trained

    def timings(self) -> Timings:
        return Timings(self.ms, self.trained, self.accepts)


def measure_latency(
    data: Data,
    n: int,
    synchronous: str,
    repeats: int,
    workdir: Path | None,
    algorithm: str = "plot",
    params: dict[str, Any] | None = None,
) -> LatencyRow:
    params = PLOT_PARAMS if params is None else params
    X, y, batches = draw_cell(data, n, WARMUP + repeats)
    with tempfile.TemporaryDirectory(prefix="bench-service-", dir=workdir) as tmp:
        db_path = Path(tmp) / "plot.db"
        cell = f"[{synchronous}, {algorithm}, n={n:,}]"
        progress(f"{cell} bulk-loading {n:,} labelled rows")
        name = prepare_database(db_path, synchronous, X, y, algorithm, params)
        progress(f"{cell} {WARMUP} + {repeats} decides, HTTP and step in turn")
        with running_server(db_path, synchronous) as url:
            http, step = time_decides(url, name, X, y, batches, algorithm, params)
    return LatencyRow(synchronous, n, http, step, algorithm, floor=algorithm == FLOOR_POLICY[0])


# -- feedback throughput -----------------------------------------------------------------------
def measure_feedback(
    data: Data, synchronous: str, n_batches: int, workdir: Path | None
) -> FeedbackRow:
    """Make n_batches x 500 pending loans (greedy cold start), then time their outcomes."""
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory(prefix="bench-service-", dir=workdir) as tmp:
        db_path = Path(tmp) / "plot.db"
        with (
            running_server(db_path, synchronous) as url,
            httpx.Client(base_url=url, timeout=HTTP_TIMEOUT_S) as client,
        ):
            create = {"name": "feedback-bench", "algorithm": "greedy", "features": N_FEATURES}
            checked(client.post("/v1/policies", json=create), 201)
            progress(f"[{synchronous}] {n_batches} decides of {FEEDBACK_BATCH} (all accepted)")
            ids: list[str] = []
            for _ in range(n_batches):
                batch = data.X[rng.integers(0, len(data.X), size=FEEDBACK_BATCH)]
                decisions = checked(
                    post(client, "/v1/policies/feedback-bench/decide", decide_body(batch))
                )["decisions"]
                if not all(d["accept"] for d in decisions):
                    raise RuntimeError("the cold start did not accept the whole batch")
                ids += [d["decision_id"] for d in decisions]
            bodies = [
                json.dumps(
                    {
                        "outcomes": [
                            {"decision_id": i, "repaid": bool(rng.random() < 0.7)}
                            for i in ids[start : start + FEEDBACK_BATCH]
                        ]
                    }
                ).encode()
                for start in range(0, len(ids), FEEDBACK_BATCH)
            ]
            progress(f"[{synchronous}] {len(ids):,} outcomes in batches of {FEEDBACK_BATCH}")
            started = time.perf_counter()
            responses = [post(client, "/v1/feedback", body) for body in bodies]
            seconds = time.perf_counter() - started
    for response in responses:
        results = checked(response)["results"]
        if any(r["status"] != "recorded" for r in results):
            raise RuntimeError("an outcome was not recorded")
    return FeedbackRow(synchronous, len(ids), seconds)


# -- report ------------------------------------------------------------------------------------
def filesystem_of(path: Path) -> str:
    """The mount type holding ``path`` (fsync costs depend on it: tmpfs makes FULL free)."""
    best, kind = "", "unknown"
    try:
        for line in Path("/proc/mounts").read_text().splitlines():
            mount, fstype = line.split()[1:3]
            if str(path).startswith(mount) and len(mount) > len(best):
                best, kind = mount, fstype
    except OSError:
        pass
    return kind


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def print_header(args: argparse.Namespace, data: Data) -> None:
    tmp = Path(args.workdir or tempfile.gettempdir()).resolve()
    print("# Decision service benchmark\n")
    if args.quick:
        print("**--quick: a smoke run; the numbers mean nothing.**\n")
    print(f"- command: `{shlex.join([sys.executable, *sys.argv])}`")
    print(
        f"- machine: {os.cpu_count()} CPUs, {platform.platform()}, {cpu_model()}; "
        f"Python {platform.python_version()}, torch {torch.__version__} "
        f"({TORCH_THREADS} thread in the server and in the step), SQLite {sqlite3.sqlite_version}"
    )
    print(f"- databases: a fresh SQLite file (WAL) per cell under {tmp} ({filesystem_of(tmp)})")
    print(f"- features: {data.source}, d = {N_FEATURES}")
    print(
        f"- decide: PLOT, default parameters but **epsilon = 1.0** (seed 0) on both sides, so "
        f"nearly every batch trains the clone (the worst case, and a stable one; with the default "
        f"0.1 only batches where a coin-selected point is a base reject do, and step times vary "
        f"batch to batch). Batches of {BATCH}, {WARMUP} warm-ups, then {args.repeats} timed. "
        f"HTTP: POST /v1/policies/{{name}}/decide from one keep-alive httpx client, bodies "
        f"encoded before the clock starts, timed on the client; step: `PLOT.decide` in this "
        f"process on the same labelled rows and batches, each batch's step right after its "
        f"HTTP decide (both sides under the same load). Last, per mode, the same with "
        f"`{FLOOR_POLICY[0]}` with steps = 0 on {FLOOR_ROWS:,} labelled rows: a policy "
        f"that trains nothing, so its HTTP - step is a lower bound of the service's cost"
    )
    print("- overhead = (HTTP p50 - step p50) / step p50; target <= 15%\n")


def print_latency(rows: list[LatencyRow]) -> None:
    print(
        "| policy | synchronous | labelled rows | HTTP p50 | HTTP p99 | step p50 | step p99 "
        "| overhead | HTTP - step, paired p50 | clone trained (HTTP / step) | same decisions |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        same = "yes" if row.http.accepts == row.step.accepts else "no"
        timed = len(row.http.ms)
        print(
            f"| {row.algorithm} | {row.synchronous} | {row.n_labelled:,} | {row.http.p50:.1f} ms "
            f"| {row.http.p99:.1f} ms | {row.step.p50:.1f} ms | {row.step.p99:.1f} ms "
            f"| {'-' if row.floor else f'{100 * row.overhead:+.1f}%'} "
            f"| {row.paired_extra_ms:.1f} ms "
            f"| {'-' if row.floor else f'{row.http.clone_trained}/{timed} / '}"
            f"{'' if row.floor else f'{row.step.clone_trained}/{timed}'} | {same} |"
        )
    print()
    for row in rows:
        if row.floor:
            floor = row.paired_extra_ms
            print(
                f"- {row.synchronous}: a decide that trains nothing ({row.algorithm}, steps = 0) "
                f"costs the service {floor:.1f} ms beyond its step, so an overhead of at most "
                f"15% needs a step of at least {floor / 0.15:.0f} ms (more for a policy that "
                f"costs the service more: compare its paired cost above)"
            )
    print()


def print_feedback(rows: list[FeedbackRow]) -> None:
    print(
        f"Feedback: POST /v1/feedback, batches of {FEEDBACK_BATCH} outcomes of a greedy policy's "
        "pending loans, one keep-alive client; target >= 5,000 outcomes/s\n"
    )
    print("| synchronous | outcomes | batch | seconds | outcomes/s |")
    print("|---|---|---|---|---|")
    for row in rows:
        print(
            f"| {row.synchronous} | {row.outcomes:,} | {FEEDBACK_BATCH} | {row.seconds:.2f} "
            f"| {row.per_second:,.0f} |"
        )


# -- main --------------------------------------------------------------------------------------
def sizes_list(text: str) -> list[int]:
    sizes = [int(part) for part in text.split(",")]
    if any(n < 1 for n in sizes):
        raise argparse.ArgumentTypeError("sizes must be >= 1")
    return sizes


def modes_list(text: str) -> list[str]:
    modes = [part.strip().upper() for part in text.split(",")]
    unknown = [mode for mode in modes if mode not in SYNCHRONOUS_MODES]
    if unknown:
        raise argparse.ArgumentTypeError(f"{unknown}: choose from {SYNCHRONOUS_MODES}")
    return modes


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", type=sizes_list, default=[1_000, 10_000, 60_000])
    parser.add_argument("--repeats", type=int, default=50, help="timed decides per cell (50)")
    parser.add_argument(
        "--synchronous",
        type=modes_list,
        default=["FULL", "NORMAL"],
        help="SQLite PRAGMA synchronous values to compare (FULL,NORMAL)",
    )
    parser.add_argument("--feedback-batches", type=int, default=20, help="of 500 outcomes (20)")
    parser.add_argument("--workdir", type=Path, help="where the temporary databases go")
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: n=1000, 5 repeats, FULL, 2 batches"
    )
    args = parser.parse_args()
    if args.quick:
        args.sizes, args.repeats, args.synchronous, args.feedback_batches = [1_000], 5, ["FULL"], 2
    return args


def main() -> None:
    args = parse_args()
    torch.set_num_threads(TORCH_THREADS)
    data = load_data()
    latency = [
        measure_latency(data, n, mode, args.repeats, args.workdir)
        for mode in args.synchronous
        for n in args.sizes
    ]
    latency += [
        measure_latency(data, FLOOR_ROWS, mode, args.repeats, args.workdir, *FLOOR_POLICY)
        for mode in args.synchronous
    ]
    feedback = [
        measure_feedback(data, mode, args.feedback_batches, args.workdir)
        for mode in args.synchronous
    ]
    print_header(args, data)
    print_latency(latency)
    print_feedback(feedback)


if __name__ == "__main__":
    main()
