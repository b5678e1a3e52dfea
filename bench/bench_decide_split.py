"""Where a decide's time goes inside the engine, without HTTP: the policy step and the service's
own parts, per call, in process.

    PLOT_DATA_DIR=../shared/datasets python bench/bench_decide_split.py

The same cell as ``bench/bench_service.py`` (a PLOT policy, default parameters but epsilon = 1,
d = 108, 5,000 labelled rows unless ``--rows`` says otherwise, on a SQLite file,
synchronous=FULL, batches of 32), driven through ``DecisionEngine.decide`` directly. The parts
are timed by wrapping the functions that do them (a wrapper costs about a microsecond); the
median per decide of each is printed, and "the rest" is the engine's decide minus the policy
step and the parts. HTTP's own cost is what
``bench/bench_service.py``'s paired difference adds to the engine's.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from bench_service import draw_cell, load_data, prepare_database, sqlite_url

import service.controls
import service.engine
from service.db.session import create_db_engine
from service.db.store import Store
from service.encoding import ApplicantEncoder
from service.engine import DecisionEngine
from service.live import LivePolicies
from service.policies.base import Policy

WARMUP = 3

# (what it is, the object holding it, its attribute): each part of a decide
PARTS: list[tuple[str, Any, str]] = [
    ("policy step (train + decide)", Policy, "decide"),
    ("store the decisions and checkpoint (one commit)", Store, "record_decisions"),
    ("catch-up check (sync point)", LivePolicies, "_catch_up"),
    ("reasons for the rejects", service.controls, "explain"),
    ("the labelled rows' mean (the reasons' reference)", Policy, "labelled_mean"),
    ("checkpoint serialisation (torch.save)", service.engine, "serialise_state"),
    ("encode the applicants", ApplicantEncoder, "encode"),
    ("results (ids, floats)", service.engine, "_results"),
]


def timed(function: Callable[..., Any], into: list[float]) -> Callable[..., Any]:
    @functools.wraps(function)
    def run(*args: Any, **kwargs: Any) -> Any:
        started = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            into.append(time.perf_counter() - started)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=100, help="timed decides (100)")
    parser.add_argument("--rows", type=int, default=5000, help="labelled rows (5,000)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    X, y, batches = draw_cell(load_data(), args.rows, WARMUP + args.repeats)
    times: defaultdict[str, list[float]] = defaultdict(list)
    for label, owner, attribute in PARTS:
        setattr(owner, attribute, timed(getattr(owner, attribute), times[label]))
    with tempfile.TemporaryDirectory(prefix="bench-split-") as tmp:
        db_path = Path(tmp) / "plot.db"
        name = prepare_database(db_path, "FULL", X, y)
        db = create_db_engine(sqlite_url(db_path), "FULL")
        engine = DecisionEngine(Store(db))
        for i, batch in enumerate(batches):
            if i == WARMUP:  # in place: the wrappers hold these lists
                for values in times.values():
                    values.clear()
            started = time.perf_counter()
            engine.decide(name, batch.tolist())
            times["engine decide, all of it"].append(time.perf_counter() - started)
        db.dispose()
    median = {label: 1000 * statistics.median(values) for label, values in times.items()}
    total = median.pop("engine decide, all of it")
    print(
        f"Engine decides, {args.rows:,} labelled rows: {args.repeats} timed after {WARMUP};"
        " median ms per decide\n"
    )
    print("| part | ms |")
    print("|---|---|")
    for label, ms in median.items():
        print(f"| {label} | {ms:.2f} |")
    print(f"| the rest (locks, bookkeeping, metrics) | {total - sum(median.values()):.2f} |")
    print(f"| **engine decide, all of it** | **{total:.2f}** |")
    print(f"| engine beyond the step | {total - median[PARTS[0][0]]:.2f} |")


if __name__ == "__main__":
    main()
