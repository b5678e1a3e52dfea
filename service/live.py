"""The live policies: the cache of policies in memory, their locks, and their checkpoints.

Invariant: a live policy's in-memory state never runs ahead of the database. The use cases
(:mod:`service.engine`) commit first and only then keep what they changed; if anything fails
half-way they :meth:`LivePolicies.evict` the policy, and the next request reloads it from what is
stored (:meth:`LivePolicies.get`).

Several processes on one database: the database is the one truth and memory a cache of it. A
request holds its policy's lock in the database too (:meth:`Store.holding`, shared by all the
processes), and before it acts it compares what its process has learnt with what is stored
(:meth:`Store.sync_point`: the checkpoint's revision and the last outcome id). If another process
decided meanwhile, the live policy takes that checkpoint (``load_state_dict``), puts the rows it
covers into its buffer (``restore_labelled``) and learns the later ones; if another process only
stored outcomes, it learns them. Either way it reaches exactly the state of one process that saw
every request (the same steps as a restart, from where it stood), so decisions do not depend on
which process answers.

The locks:

- ``LivePolicy.lock``, one per live policy: every request on the policy holds it, so decide,
  feedback and history on one policy are serialised (a training step never interleaves with an
  update). Feedback holds the locks of all the policies it touches (:meth:`LivePolicies.hold_many`,
  in policy-id order: no deadlock) across insert, commit and learn, so rows enter a policy's
  buffer in outcome-id order, the order a restart replays them in.
- the policy's lock in the database, taken after ``LivePolicy.lock`` and in the same order, held
  as long: serialises the processes.
- one loading lock per policy name: at most one thread loads a policy; loading one policy does not
  hold up requests on the others.
- the cache lock: guards the two dictionaries (live policies by name, loading locks by name) and
  nothing else; it is never held while loading, training or touching the database.

A thread that waited on the lock of a policy that was evicted meanwhile (``valid`` False) lets it
go and takes the reloaded one. At most ``max_live`` policies stay in memory: loading one more
evicts the least recently used that no request holds.
"""

from __future__ import annotations

import io
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from service.core.errors import NotFound, Problem, ServiceError, Unavailable
from service.db.store import Store
from service.domain import Checkpoint, LabelledRows, PolicyRecord, SyncPoint
from service.encoding import ApplicantEncoder
from service.policies import Policy, make_policy

log = logging.getLogger("service.engine")


@dataclass
class LivePolicy:
    """A policy in memory: the model, its encoder, its lock and how far it has got."""

    record: PolicyRecord
    policy: Policy
    encoder: ApplicantEncoder
    lock: threading.Lock
    # what the model has reached: the revision of the checkpoint it started from or wrote, and
    # the highest outcome id it has learnt (restored or learnt); see Store.sync_point
    reached: SyncPoint
    valid: bool = True  # False once evicted: a thread that waited on the lock must reload

    def freeze_schema(self, schema: dict[str, Any] | None) -> None:
        """Adopt the applicant statistics just frozen (and stored) by a first batch."""
        if schema is not None:
            self.record = replace(self.record, schema=schema)
            self.encoder = ApplicantEncoder(self.record.n_features, schema)


def serialise_state(policy: Policy) -> bytes:
    """The policy's ``state_dict`` as a checkpoint blob (``torch.save``)."""
    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    return buffer.getvalue()


def deserialise_state(blob: bytes) -> dict[str, Any]:
    """A checkpoint blob back into a ``state_dict`` (tensors and plain data only)."""
    return torch.load(io.BytesIO(blob), weights_only=True)


def no_policy(name: str) -> NotFound:
    return NotFound(Problem(("path", "name"), f"no policy named {name!r}", "not_found"))


class LivePolicies:
    """The policies in memory, loaded from the store on first use.

    Parameters
    ----------
    store
        Where policies, checkpoints and buffers are read from.
    max_live
        The most policies kept in memory (least recently used evicted first).
    """

    def __init__(self, store: Store, max_live: int = 256):
        self.store = store
        self.max_live = max_live
        self._live: OrderedDict[str, LivePolicy] = OrderedDict()
        self._loading: dict[str, threading.Lock] = {}
        self._cache_lock = threading.Lock()
        self._names: dict[int, str] = {}

    def get(self, name: str) -> LivePolicy:
        """The live policy named ``name``, loaded if need be (one loader per policy).

        Raises :class:`NotFound` for an unknown name (which leaves nothing behind) and
        :class:`Unavailable` when its stored state cannot be read.
        """
        with self._cache_lock:
            live = self._live.get(name)
            if live is not None:
                self._live.move_to_end(name)
                return live
            known = name in self._loading
        if not known and self.store.get_policy(name) is None:
            raise no_policy(name)
        with self._cache_lock:
            loading = self._loading.setdefault(name, threading.Lock())
        with loading:
            with self._cache_lock:
                live = self._live.get(name)
            if live is not None:
                return live
            try:
                live = self._load(name)
            except ServiceError:
                raise
            except Exception as error:  # a stored state that cannot be read: not this request's
                log.exception("policy %s cannot be loaded", name)
                raise Unavailable(
                    Problem(
                        ("path", "name"),
                        f"policy {name!r} cannot be loaded: {error}",
                        "policy_unavailable",
                    )
                ) from error
            with self._cache_lock:
                self._live[name] = live
                self._evict_beyond_bound(keep=name)
            return live

    def _evict_beyond_bound(self, keep: str) -> None:
        """Drop least recently used policies no request holds until at most ``max_live`` stay
        (the cache lock is held), never ``keep``, the one just loaded for a request: the cache
        may then overshoot while more are held (a feedback over many policies). The database
        has all they knew: a later request reloads them."""
        for name, live in list(self._live.items()):
            if len(self._live) <= self.max_live:
                return
            if name == keep:
                continue
            if live.lock.acquire(blocking=False):
                live.valid = False
                del self._live[name]
                live.lock.release()
                log.info("evicted policy %s from memory (least recently used)", name)

    def name_of(self, policy_id: int) -> str:
        """The name of the policy with id ``policy_id`` (it must exist)."""
        if policy_id not in self._names:
            self._names.update({r.id: r.name for r in self.store.list_policies()})
        return self._names[policy_id]

    def evict(self, live: LivePolicy) -> None:
        """Drop ``live`` from memory: its next request reloads it from the database."""
        live.valid = False
        with self._cache_lock:
            if self._live.get(live.record.name) is live:
                del self._live[live.record.name]
        log.warning("dropped policy %s from memory: it reloads from the database", live.record.name)

    @contextmanager
    def evicting_on_failure(self, *lives: LivePolicy) -> Iterator[None]:
        """Evict ``lives`` if the block raises: they may have trained or learnt what is not
        stored. A :class:`ServiceError` raised before anything changed should be raised
        outside such a block."""
        try:
            yield
        except BaseException:
            for live in lives:
                self.evict(live)
            raise

    @contextmanager
    def hold(self, name: str) -> Iterator[LivePolicy]:
        """The live policy, up to date with the database, its locks held for the block."""
        with self.hold_many([name]) as (live,):
            yield live

    @contextmanager
    def hold_many(self, names: Sequence[str]) -> Iterator[list[LivePolicy]]:
        """Several policies, each up to date with the database, their locks (in-process, then
        in the database) taken in the given (policy-id) order and held for the block."""
        while True:
            held: list[LivePolicy] = []
            try:
                for name in names:
                    live = self.get(name)
                    live.lock.acquire()
                    held.append(live)
            except BaseException:  # a later policy cannot be loaded: let the earlier ones go
                for live in reversed(held):
                    live.lock.release()
                raise
            if all(live.valid for live in held):
                break
            for live in reversed(held):
                live.lock.release()
        try:
            with self.store.holding([live.record.id for live in held]):
                with self.evicting_on_failure(*held):
                    for live in held:
                        self._catch_up(live)
                yield held
        finally:
            for live in reversed(held):
                live.lock.release()

    def _catch_up(self, live: LivePolicy) -> None:
        """Bring ``live`` up to what is stored, if another process moved it on (its database
        lock is held): take a newer checkpoint and the rows it covers, learn later outcomes."""
        stored = self.store.sync_point(live.record.id)
        if stored.mode != live.record.mode:  # switched (shadow <-> live) by some process
            live.record = replace(live.record, mode=stored.mode)
        if stored == live.reached:
            return
        record = live.record
        after = live.reached.last_outcome_id
        rows = self.store.labelled_rows(record.id, record.n_features, after=after)
        checkpoint = None
        if stored.revision != live.reached.revision:
            checkpoint = self.store.latest_checkpoint(record.id)
        if checkpoint is not None and checkpoint.last_outcome_id < after:
            # This copy was loaded without the lock and read rows stored after a checkpoint it
            # did not read: rebuild it from what is stored now (the lock is held: consistent).
            fresh = self._load(record.name)
            live.record, live.policy, live.encoder = fresh.record, fresh.policy, fresh.encoder
            live.reached = fresh.reached
            return
        if live.encoder.needs_statistics:  # another process may have frozen them since
            refreshed = self.store.get_policy(record.name)
            if refreshed is not None:
                live.record = refreshed
                live.encoder = ApplicantEncoder(refreshed.n_features, refreshed.schema)
        _apply(live.policy, checkpoint, rows)
        live.reached = SyncPoint(
            stored.revision if checkpoint is None else checkpoint.revision,
            int(rows.outcome_ids[-1]) if len(rows.outcome_ids) else after,
        )
        log.info(
            "policy %s caught up with the database: revision %d, %d outcomes",
            record.name,
            live.reached.revision,
            len(rows.y),
        )

    def _load(self, name: str) -> LivePolicy:
        """Rebuild a policy from the store: its checkpoint, then its buffer (:func:`_apply`)."""
        record = self.store.get_policy(name)
        if record is None:
            raise no_policy(name)
        started = time.perf_counter()
        policy = make_policy(record.algorithm, record.n_features, **record.params)
        # The checkpoint first: the rows read after it include every row it covers (a policy's
        # outcomes are stored under its lock, so they are committed in id order).
        checkpoint = self.store.latest_checkpoint(record.id)
        rows = self.store.labelled_rows(record.id, record.n_features)
        restored = _apply(policy, checkpoint, rows)
        # The configuration read again, last: a first decide or import that another process
        # committed meanwhile froze the scaling statistics in the transaction of the checkpoint
        # or rows read above, so this read is at least as new as they are.
        record = self.store.get_policy(name) or record
        reached = SyncPoint(
            0 if checkpoint is None else checkpoint.revision,
            int(rows.outcome_ids[-1]) if len(rows.outcome_ids) else 0,
        )
        self._names[record.id] = record.name
        log.info(
            "loaded policy %s: model version %d, %d labelled rows (%d after the checkpoint) "
            "in %.0f ms",
            name,
            policy.model_version,
            len(rows.y),
            len(rows.y) - restored,
            1000 * (time.perf_counter() - started),
        )
        return LivePolicy(
            record,
            policy,
            ApplicantEncoder(record.n_features, record.schema),
            threading.Lock(),
            reached,
        )


def _apply(policy: Policy, checkpoint: Checkpoint | None, rows: LabelledRows) -> int:
    """Move ``policy`` on by a stored ``checkpoint`` (if any) and labelled ``rows`` that follow
    what it has: rows up to the checkpoint's last outcome id are already in its state and go
    into the buffer only (``restore_labelled``); later ones are learnt (``learn``) in their
    outcome-id order, grouped as they were first learnt. From a fresh policy and all the rows
    this is a restart; from a live one and the rows after its last, a catch-up. Either way it
    gives exactly the state of a process that never stopped. Returns the rows restored."""
    restored = 0
    if checkpoint is not None:
        policy.load_state_dict(deserialise_state(checkpoint.state))
        restored = int(np.searchsorted(rows.outcome_ids, checkpoint.last_outcome_id, "right"))
        if restored:
            policy.restore_labelled(rows.X[:restored], rows.y[:restored])
    start = restored
    for end in range(restored + 1, len(rows.y) + 1):
        if end == len(rows.y) or rows.learn_batches[end] != rows.learn_batches[start]:
            policy.learn(rows.X[start:end], rows.y[start:end])
            start = end
    return restored
