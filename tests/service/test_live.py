"""The live-policy cache on its own: real threads, a real SQLite file, no HTTP."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from service.core.errors import NotFound
from service.db.migrate import upgrade_to_head
from service.db.session import create_db_engine
from service.db.store import Store
from service.domain import OutcomeItem, PolicySpec
from service.engine import DecisionEngine
from service.live import LivePolicies, LivePolicy, deserialise_state, serialise_state
from service.policies import make_policy

SMALL = {"steps": 2, "clone_steps": 2, "hidden": 4, "seed": 1}
TIMEOUT = 30


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    db = create_db_engine(f"sqlite:///{tmp_path / 'live.db'}")
    upgrade_to_head(db)
    store = Store(db)
    engine = DecisionEngine(store)
    for name in ("a", "b"):
        engine.create_policy(PolicySpec(name, "plot", dict(SMALL), features=3))
    yield store
    db.dispose()


class Counting(LivePolicies):
    """Counts loads; a load of a name in ``slow`` waits until ``release`` is set."""

    def __init__(self, store: Store):
        super().__init__(store)
        self.loads: dict[str, int] = {}
        self.slow: set[str] = set()
        self.loading = threading.Event()
        self.release = threading.Event()

    def _load(self, name: str) -> LivePolicy:
        self.loads[name] = self.loads.get(name, 0) + 1
        if name in self.slow:
            self.loading.set()
            assert self.release.wait(TIMEOUT)
        return super()._load(name)


def _run(*targets) -> None:
    threads = [threading.Thread(target=t) for t in targets]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(TIMEOUT)
        assert not thread.is_alive()


def test_concurrent_first_requests_load_a_policy_once(store):
    live = Counting(store)
    got: list[LivePolicy] = []
    barrier = threading.Barrier(8)

    def first_request() -> None:
        barrier.wait(TIMEOUT)
        got.append(live.get("a"))

    _run(*[first_request] * 8)
    assert live.loads == {"a": 1}
    assert len(got) == 8 and all(g is got[0] for g in got)


def test_loading_one_policy_does_not_hold_up_another(store):
    live = Counting(store)
    live.slow.add("a")
    loader = threading.Thread(target=live.get, args=("a",))
    loader.start()
    assert live.loading.wait(TIMEOUT)  # a is being loaded, and stays so
    started = time.monotonic()
    assert live.get("b").record.name == "b"
    assert time.monotonic() - started < TIMEOUT / 2
    live.release.set()
    loader.join(TIMEOUT)
    assert live.loads == {"a": 1, "b": 1}


def test_hold_serialises_the_requests_on_one_policy(store):
    live = LivePolicies(store)
    inside, overlaps = [0], []
    guard = threading.Lock()

    def request() -> None:
        for _ in range(20):
            with live.hold("a"):
                with guard:
                    inside[0] += 1
                    overlaps.append(inside[0])
                time.sleep(0.001)
                with guard:
                    inside[0] -= 1

    _run(*[request] * 4)
    assert max(overlaps) == 1 and len(overlaps) == 80


def test_a_waiter_on_an_evicted_policy_takes_the_reloaded_one(store):
    live = Counting(store)
    holding, waiting = threading.Event(), threading.Event()
    seen: list[LivePolicy] = []

    def first() -> None:
        with live.hold("a") as held:
            holding.set()
            assert waiting.wait(TIMEOUT)
            time.sleep(0.05)  # the second thread is blocked on the lock by now
            live.evict(held)
            seen.append(held)

    def second() -> None:
        assert holding.wait(TIMEOUT)
        waiting.set()
        with live.hold("a") as held:
            seen.append(held)

    _run(first, second)
    evicted, reloaded = seen
    assert not evicted.valid and reloaded.valid and reloaded is not evicted
    assert live.loads == {"a": 2}
    assert live.get("a") is reloaded


def test_hold_many_in_one_order_never_deadlocks(store):
    live = LivePolicies(store)
    done = []

    def request() -> None:
        for _ in range(50):
            with live.hold_many(["a", "b"]) as held:
                assert [h.record.name for h in held] == ["a", "b"]
        done.append(True)

    _run(*[request] * 4)
    assert len(done) == 4


def test_evicting_on_failure_drops_the_policy_and_reraises(store):
    live = Counting(store)
    with pytest.raises(RuntimeError), live.hold("a") as held, live.evicting_on_failure(held):
        raise RuntimeError("commit failed")
    assert not held.valid
    assert live.get("a") is not held and live.loads == {"a": 2}


def test_an_unknown_name_leaves_nothing_behind(store):
    live = LivePolicies(store)
    with pytest.raises(NotFound):
        live.get("nope")
    assert live._loading == {} and live._live == {}


def test_a_reload_rebuilds_the_state_from_the_checkpoint_and_the_buffer(store):
    engine = DecisionEngine(store)
    rng = np.random.default_rng(0)
    for _ in range(3):
        X = rng.standard_normal((6, 3)).tolist()
        results = engine.decide("a", X)
        outcomes = [r.decision_id for r in results if r.accept]
        engine.feedback([OutcomeItem(d, bool(i % 2)) for i, d in enumerate(outcomes)])
    kept = engine.live.get("a")
    fresh = LivePolicies(store).get("a")  # as after a restart
    probe = rng.standard_normal((5, 3)).astype(np.float32)
    assert fresh is not kept and fresh.policy.model_version == kept.policy.model_version
    np.testing.assert_array_equal(
        fresh.policy.decide(probe).accept, kept.policy.decide(probe).accept
    )


def test_the_checkpoint_blob_round_trips():
    policy = make_policy("plot", 3, **SMALL)
    policy.learn(np.ones((4, 3), np.float32), np.array([1, 0, 1, 1], np.float32))
    policy.decide(np.zeros((2, 3), np.float32))
    copy = make_policy("plot", 3, **SMALL)
    copy.load_state_dict(deserialise_state(serialise_state(policy)))
    assert copy.state_dict().keys() == policy.state_dict().keys()
    assert copy.model_version == policy.model_version == 1
