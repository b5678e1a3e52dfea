"""The live-policy cache on its own: real threads, a real SQLite file, no HTTP."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import text

from service.core.errors import NotFound, Unavailable
from service.db.migrate import upgrade_to_head
from service.db.session import create_db_engine
from service.db.store import Store, features_to_bytes
from service.domain import HistoryLoan, OutcomeItem, PolicySpec, SyncPoint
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


def _two_processes(path: Path) -> tuple[DecisionEngine, DecisionEngine]:
    """Two engines on one SQLite file, each with its own connections and cache: the code path
    of two server processes (the flock files serialise them as they would processes)."""
    engines = []
    for _ in range(2):
        db = create_db_engine(f"sqlite:///{path}")
        upgrade_to_head(db)
        engines.append(DecisionEngine(Store(db)))
    return engines[0], engines[1]


NAMED = {"fields": [{"name": "age", "type": "numeric"}, {"name": "income", "type": "numeric"}]}


@pytest.mark.parametrize("first_write", ["import", "decide"])
def test_statistics_frozen_by_another_process_reach_a_loaded_copy(tmp_path, first_write):
    """B has the policy in memory before A's first import or decide freezes the scaling: B
    must take A's statistics, not freeze its own (which would rescale the stored rows)."""
    a, b = _two_processes(tmp_path / "two.db")
    a.create_policy(PolicySpec("p", "plot", dict(SMALL), schema=NAMED))
    b.live.get("p")  # loaded, unfrozen
    first = [{"age": 20.0 + i, "income": 1000.0 * i} for i in range(20)]
    if first_write == "import":
        a.import_history("p", first, [i % 2 == 0 for i in range(20)])
    else:
        a.decide("p", first)
    frozen = a.record("p").schema
    b.decide("p", [{"age": 60.0, "income": 50.0}, {"age": 61.0, "income": 70.0}])
    assert b.record("p").schema == frozen
    assert b.live.get("p").encoder.schema == frozen


def test_a_feedback_that_cannot_load_a_policy_releases_the_others(store):
    """Feedback over a and b where b cannot be loaded: 503 for it, and a stays usable."""
    engine = DecisionEngine(store)
    ids = {n: [r.decision_id for r in engine.decide(n, [[1.0, 2.0, 3.0]])] for n in ("a", "b")}
    engine.live.evict(engine.live.get("b"))
    with store._write.begin() as session:  # b's checkpoint unreadable
        session.execute(text("UPDATE checkpoints SET state = x'00' WHERE policy_id = 2"))
    with pytest.raises(Unavailable):
        engine.feedback([OutcomeItem(ids["a"][0], True), OutcomeItem(ids["b"][0], True)])
    done = threading.Event()
    threading.Thread(target=lambda: (engine.decide("a", [[0.0, 0.0, 0.0]]), done.set())).start()
    assert done.wait(TIMEOUT), "a's lock was left held"


def test_feedback_over_more_policies_than_the_cache_holds(tmp_path):
    """max_live 2 and a feedback over 3 policies: the cache overshoots instead of evicting the
    policy it just loaded for the request (which looped for ever)."""
    db = create_db_engine(f"sqlite:///{tmp_path / 'small.db'}")
    upgrade_to_head(db)
    engine = DecisionEngine(Store(db), max_live=2)
    items = []
    for name in ("a", "b", "c"):
        engine.create_policy(PolicySpec(name, "plot", dict(SMALL), features=3))
        items.append(OutcomeItem(engine.decide(name, [[1.0, 1.0, 1.0]])[0].decision_id, True))
    done = threading.Event()
    threading.Thread(target=lambda: (engine.feedback(items), done.set()), daemon=True).start()
    assert done.wait(TIMEOUT)
    assert engine.stats(1).outcomes == engine.stats(3).outcomes == 1


def test_a_decide_on_a_copy_that_missed_a_change_stores_nothing(tmp_path):
    """The fence under the lock: a copy whose 'reached' is not what is stored (as if its lock
    had been lost while another process decided) is refused (503 policy_moved), nothing stored,
    and the next request reloads and goes on."""
    a, b = _two_processes(tmp_path / "fence.db")
    a.create_policy(PolicySpec("p", "plot", dict(SMALL), features=3))
    a.decide("p", [[1.0, 1.0, 1.0]])
    live = a.live.get("p")
    b.decide("p", [[2.0, 2.0, 2.0]])
    stale = live.reached
    with a.live.hold("p") as held:  # caught up; now pretend it had not been
        held.reached = SyncPoint(stale.revision - 1, stale.last_outcome_id)
        with pytest.raises(Unavailable) as refused, a.live.evicting_on_failure(held):
            a.store.record_decisions(1, [], b"", 0, expected=held.reached)
    assert refused.value.problems[0].type == "policy_moved"
    assert a.stats(1).decisions == 2
    assert a.decide("p", [[3.0, 3.0, 3.0]])[0].model_version == 0  # reloaded, goes on


def test_feedback_and_imports_are_fenced_too(store):
    """A copy whose last outcome id is not the stored one stores no outcomes and no loan book
    (503 policy_moved); with the right one both go through."""
    engine = DecisionEngine(store)
    decided = engine.decide("a", [[1.0, 2.0, 3.0], [3.0, 2.0, 1.0]])
    first, second = (OutcomeItem(d.decision_id, True) for d in decided)
    engine.feedback([first])
    last = engine.live.get("a").reached.last_outcome_id
    with pytest.raises(Unavailable, match="changed in another process"):
        store.record_outcomes([second], {1: 3}, expected={1: last - 1})
    loan = [HistoryLoan(None, features_to_bytes(np.ones(3, np.float32)), True)]
    with pytest.raises(Unavailable, match="changed in another process"):
        store.record_history(1, loan, expected_last_outcome_id=last - 1)
    assert engine.stats(1).outcomes == 1 and engine.stats(1).history == 0
    store.record_outcomes([second], {1: 3}, expected={1: last})
    assert engine.stats(1).outcomes == 2
