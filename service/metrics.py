"""Prometheus metrics, on a registry of the app's own (tests build many apps in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest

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
        self.pending = Gauge(
            "plot_pending_decisions",
            "Accepted decisions awaiting an outcome",
            ["policy"],
            registry=r,
        )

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

    def set_pending(self, policy: str, pending: int) -> None:
        self.pending.labels(policy).set(pending)

    def render(self) -> bytes:
        return generate_latest(self.registry)
