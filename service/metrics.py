"""Prometheus metrics, on a registry of the app's own (tests build many apps in one process)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

log = logging.getLogger("service.metrics")

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

# Decide latency spans a cold start (under a millisecond) to PLOT's clone on a big buffer.
_DECIDE_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class ServiceMetrics:
    """The service's counters, gauges and histograms, all on ``self.registry``."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter(
            "plot_http_requests_total",
            "HTTP requests, by route and status",
            ["method", "route", "status"],
            registry=r,
        )
        self.request_latency = Histogram(
            "plot_http_request_duration_seconds",
            "HTTP request latency, by route",
            ["method", "route"],
            registry=r,
        )
        self.decide_latency = Histogram(
            "plot_decide_duration_seconds",
            "Decide latency in the engine (train, decide, commit)",
            ["policy"],
            buckets=_DECIDE_BUCKETS,
            registry=r,
        )
        self.decisions = Counter(
            "plot_decisions_total", "Applicants decided", ["policy"], registry=r
        )
        self.accepts = Counter("plot_accepts_total", "Applicants accepted", ["policy"], registry=r)
        self.exploratory_accepts = Counter(
            "plot_exploratory_accepts_total",
            "Accepts the base model would have rejected (optimism)",
            ["policy"],
            registry=r,
        )
        self.outcomes = Counter(
            "plot_outcomes_total",
            "Outcomes stored and learnt, by source (client, deadline)",
            ["policy", "source"],
            registry=r,
        )
        self.pending = PendingDecisions()
        r.register(self.pending)

    def observe_request(self, method: str, route: str, status: int, seconds: float) -> None:
        self.requests.labels(method, route, str(status)).inc()
        self.request_latency.labels(method, route).observe(seconds)

    def observe_decide(
        self, policy: str, seconds: float, decided: int, accepted: int, exploratory: int
    ) -> None:
        self.decide_latency.labels(policy).observe(seconds)
        self.decisions.labels(policy).inc(decided)
        self.accepts.labels(policy).inc(accepted)
        self.exploratory_accepts.labels(policy).inc(exploratory)

    def observe_outcomes(self, policy: str, source: str, n: int) -> None:
        self.outcomes.labels(policy, source).inc(n)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class PendingDecisions(Collector):
    """``plot_pending_decisions{policy}``, read from the database at each scrape.

    A gauge of state that every process shares: kept per process, it would be each process's
    own, stale view (outcomes land on any process). Read at scrape time from the counters that
    the writing transactions keep (one query), every process reports the same figure, for every
    policy, loaded or not. Until :meth:`read_from` is called (the app's start-up), and if the
    database does not answer, it reports nothing: the rest of the scrape still comes back.
    """

    NAME = "plot_pending_decisions"
    HELP = "Accepted decisions awaiting an outcome (from the database: the same on every process)"

    def __init__(self) -> None:
        self._read: Callable[[], Mapping[str, int]] | None = None

    def read_from(self, read: Callable[[], Mapping[str, int]]) -> None:
        """Where the counts come from: ``{policy name: pending}``."""
        self._read = read

    def describe(self) -> Iterator[Metric]:
        # without it, registering would call collect(), before the database is there
        yield GaugeMetricFamily(self.NAME, self.HELP, labels=["policy"])

    def collect(self) -> Iterator[Metric]:
        if self._read is None:
            return
        try:
            counts = self._read()
        except Exception as error:  # a scrape must not fail because the database did
            log.warning("pending decisions not reported: database: %s", type(error).__name__)
            return
        family = GaugeMetricFamily(self.NAME, self.HELP, labels=["policy"])
        for name, pending in sorted(counts.items()):
            family.add_metric([name], pending)
        yield family
