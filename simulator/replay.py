"""Replay a data set against the decision server over HTTP, as a lender's systems would.

    python -m simulator replay --url http://127.0.0.1:8000 --dataset adult --policy plot,greedy \
        --delay geometric:20 --steps 2000 --seeds 3 --out runs/replay
    plot-sim --spawn --dataset synthetic --policy plot,greedy       # starts its own server

Each replay creates a fresh policy on the server, sends every batch to its decide endpoint and
the outcomes of accepted applicants to the feedback endpoint after the simulated delay, and
computes what the in-process runner computes, into the same files.

The lending controls (``--rules``, ``--exploration-budget``, ``--monitor``, ``--shadow``;
:mod:`simulator.controls` says what each sends and what reward means in shadow mode) go with the
policy's creation and each decide; each run's record then holds what the server reports of them
(the group tables, the shadow stats, the budget's window) and summary.md their tables.
"""

from __future__ import annotations

import contextlib
import math
import shlex
import sys
import tempfile
import uuid
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from tqdm import tqdm

from service.policies import Decisions
from simulator.cli_args import parse_args
from simulator.controls import (
    ApplicantForm,
    Controls,
    ControlsError,
    applicant_form,
    parse_budget,
    parse_edges,
    parse_shadow,
    read_rules,
    window_spend,
)
from simulator.datasets import Dataset
from simulator.incumbent import History, Incumbent
from simulator.protocol import Episode, batches, episode_history, run_episode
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
    rules: list[dict[str, Any]] | None = field(default=None, metadata={"parse": read_rules})
    """JSON file of hard rules in the API's form, e.g. [{"name": "adult", "field": "age",
    "op": ">=", "value": 25}]; a field is a raw column of the data set (age) or x<i>, encoded
    column i (simulator/controls.py)"""
    exploration_budget: dict[str, Any] | None = field(
        default=None, metadata={"parse": parse_budget}
    )
    """the policy's exploration budget, key=value,...: max_accepts=5,max_expected_loss=2.0,
    window_batches=10 (any of the three)"""
    monitor: list[str] = field(default_factory=list)
    """a field to report outcomes by group for (repeatable or comma-separated): a raw column
    (sex, race, age) sent as a non-input field, or x<i>"""
    monitor_edges: list[tuple[str, list[float]]] = field(
        default_factory=list, metadata={"parse": parse_edges}
    )
    """a monitored numeric field's bucket edges, FIELD=E1,E2,... (repeatable; default: the
    server's 10 buckets of equal width)"""
    shadow: str | None = field(default=None, metadata={"parse": parse_shadow})
    """'incumbent': the policy runs in shadow mode beside the --start incumbent scenario's
    scorecard, which makes the loans (the record's reward is theirs)"""

    def controls(self) -> Controls:
        """The lending controls these flags ask for."""
        return Controls.from_flags(
            self.rules, self.exploration_budget, self.monitor, self.monitor_edges, self.shadow
        )


def policy_body(
    algorithm: str,
    params: dict[str, Any],
    n_features: int,
    max_exploratory: int | None = None,
    name: str | None = None,
) -> dict[str, Any]:
    """A ``POST /v1/policies`` body for a fresh vector policy (a new name unless given)."""
    # JSON has no infinity: the API spells an unbounded parameter (PLOT's radius) null
    params = {k: None if isinstance(v, float) and math.isinf(v) else v for k, v in params.items()}
    body: dict[str, Any] = {
        "name": name or f"replay-{algorithm}-{uuid.uuid4().hex[:8]}",
        "algorithm": algorithm,
        "params": params,
        "features": n_features,
    }
    if max_exploratory is not None:
        body["max_exploratory"] = max_exploratory
    return body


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
        body = policy_body(algorithm, params, n_features, max_exploratory, name)
        _check(http.post("/v1/policies", json=body))
        return cls(http, body["name"])

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        ids, decisions, _ = self._decide({"applicants": X.tolist()})
        return ids, decisions

    def _decide(self, body: dict[str, Any]) -> tuple[list[Any], Decisions, list[dict[str, Any]]]:
        """POST .../decide with ``body``: the ids, the decisions, and the response's items."""
        response = self.http.post(f"/v1/policies/{self.name}/decide", json=body)
        decisions = _check(response).json()["decisions"]
        column = lambda key, kind: np.array([d[key] for d in decisions], dtype=kind)  # noqa: E731
        return (
            [d["decision_id"] for d in decisions],
            Decisions(
                accept=column("accept", bool),
                p_base=column("p_base", float),
                p_decide=column("p_decide", float),
                exploratory=column("exploratory", bool),
                pseudo_labelled=column("pseudo_labelled", bool),
            ),
            decisions,
        )

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        """One POST /v1/policies/{name}/history with these loans (all or nothing)."""
        self._post_history(X.tolist(), y)

    def _post_history(self, applicants: list[Any], y: np.ndarray) -> None:
        loans = [
            {"applicant": x, "repaid": bool(label)}
            for x, label in zip(applicants, y.tolist(), strict=True)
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


class ControlledClient(HttpClient):
    """The client of a policy under lending controls (:mod:`simulator.controls`).

    A schema policy's applicants carry raw columns of their data set rows, and the arrays the
    protocol hands a client do not say which rows they are. So this client follows the
    protocol's order itself: the history loans first (``history.accepted``, in the order
    :func:`~simulator.protocol.run_episode` imports them), then the batches of
    :meth:`schedule`, which the episode must be given; each is checked against the array the
    protocol hands over. It also keeps, batch by batch, what the record reports of the controls.
    """

    def __init__(
        self,
        http: httpx.Client,
        name: str,
        controls: Controls,
        dataset: Dataset,
        history: History,
        form: ApplicantForm | None,
    ):
        super().__init__(http, name)
        self.controls, self.dataset, self.form = controls, dataset, form
        self.incumbent: Incumbent | None = history.incumbent if controls.shadow else None
        self._history_rows, self._history_next = history.accepted, 0
        self._rows: np.ndarray | None = None
        self.rule_rejects = 0
        self.spend: list[tuple[int, float]] = []  # per batch: exploratory accepts, 1 - p_base
        self.decided = self.policy_accepts = 0
        self.policy_reward = 0.0

    @classmethod
    def start(
        cls,
        http: httpx.Client,
        algorithm: str,
        params: dict[str, Any],
        dataset: Dataset,
        controls: Controls,
        history: History,
        max_exploratory: int | None = None,
    ) -> ControlledClient:
        """Create the policy: a schema policy if the controls name fields, with the rules, the
        budget and the mode. A 422 is a :class:`ControlsError` naming what the server refused."""
        form = applicant_form(dataset, controls) if controls.named_fields else None
        body = policy_body(algorithm, params, dataset.n_features, max_exploratory)
        if form is not None:
            del body["features"]
            body["schema"] = form.schema
        body.update(controls.policy_body())
        response = http.post("/v1/policies", json=body)
        if response.status_code == 422:
            problems = "; ".join(
                f"{'.'.join(map(str, p.get('loc', [])))}: {p.get('msg')}"
                for p in response.json().get("detail", [])
            )
            raise ControlsError(f"the server refused the policy's controls: {problems}")
        _check(response)
        return cls(http, body["name"], controls, dataset, history, form)

    def schedule(self, rows: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
        """``rows``, batch by batch, noting each as the next decide's."""
        for batch in rows:
            self._rows = batch
            yield batch

    def _applicants(self, X: np.ndarray, rows: np.ndarray) -> list[Any]:
        if len(rows) != len(X) or not np.array_equal(self.dataset.X[rows], X):
            raise RuntimeError("the replay lost track of which data set rows it sends")
        return X.tolist() if self.form is None else self.form.applicants(X, rows)

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        rows, self._rows = self._rows, None
        if rows is None:
            raise RuntimeError("a controlled replay decides the batches of its schedule only")
        body: dict[str, Any] = {"applicants": self._applicants(X, rows)}
        if self.incumbent is not None:
            body["incumbent"] = self.incumbent.accepts(X).tolist()
        ids, decisions, items = self._decide(body)
        self.rule_rejects += sum(item.get("rule") is not None for item in items)
        explored = decisions.accept & decisions.exploratory
        self.spend.append((int(explored.sum()), float((1.0 - decisions.p_base[explored]).sum())))
        self.decided += len(rows)
        if self.incumbent is not None:
            would = np.array([bool(item["policy_accept"]) for item in items])
            self.policy_accepts += int(would.sum())
            self.policy_reward += float((would * (2.0 * self.dataset.y[rows] - 1.0)).sum())
        return ids, decisions

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        start, self._history_next = self._history_next, self._history_next + len(X)
        self._post_history(self._applicants(X, self._history_rows[start : start + len(X)]), y)

    def groups(self, field: str) -> list[dict[str, Any]]:
        """``GET /v1/policies/{name}/groups?field=...``, every page."""
        params: dict[str, Any] = {"field": field, "limit": 1000, "offset": 0}
        if field in self.controls.edges:
            params["edges"] = ",".join(repr(e) for e in self.controls.edges[field])
        table: list[dict[str, Any]] = []
        while True:
            page = _check(self.http.get(f"/v1/policies/{self.name}/groups", params=params)).json()
            table += page["groups"]
            if page["next"] is None:
                return table
            params["offset"] = page["next"]

    def results(self) -> dict[str, Any]:
        """What the run's record adds: the settings, and per control what the server reports
        (and what this client counted)."""
        out: dict[str, Any] = {"controls": self.controls.describe()}
        policy = _check(self.http.get(f"/v1/policies/{self.name}")).json()
        if self.controls.rules:
            out["rule_rejects"] = self.rule_rejects
        budget = self.controls.exploration_budget
        if budget is not None:
            window = budget.get("window_batches", 1)
            # the server's window at the end, and the most any window of the run spent
            out["exploration"] = {**policy["exploration"], **window_spend(self.spend, window)}
        if self.controls.monitor:
            out["groups"] = {field: self.groups(field) for field in self.controls.monitor}
        if self.controls.shadow:
            out["shadow"] = policy["shadow"]
            out["shadow_policy_reward"] = self.policy_reward
            out["shadow_policy_accept_rate"] = self.policy_accepts / max(self.decided, 1)
        return out


def protocol_batches(dataset: Dataset, episode: Episode, history: History) -> Iterator[np.ndarray]:
    """The batches :func:`~simulator.protocol.run_episode` draws when given no schedule: the
    same generator from the same first row (after the history rows for an incumbent start in
    file order)."""
    incumbent_file = episode.start == "incumbent" and episode.order == "file"
    first_row = len(history.rows) if incumbent_file else 0
    return batches(dataset, episode, np.random.default_rng(episode.seed), first_row)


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
    controls = args.controls()
    if controls.named_fields:  # a field a data set lacks: said before anything runs
        for name in [n for n in args.datasets.split(",") if n]:
            applicant_form(load(args, name), controls)
    runs = plan(args)

    def records() -> Iterator[dict[str, Any]]:
        with httpx.Client(base_url=url, headers=headers, timeout=120) as http:
            for run in runs:
                seed_everything(run.seed)
                dataset = load(args, run.dataset)
                params = {"seed": run.seed, **run.params}
                episode = episode_of(args, run.seed)
                client: HttpClient
                schedule, history = None, None
                if controls.active:
                    history = episode_history(dataset, episode)
                    controlled = ControlledClient.start(
                        http,
                        run.algorithm,
                        params,
                        dataset,
                        controls,
                        history,
                        args.max_exploratory,
                    )
                    client = controlled
                    schedule = controlled.schedule(protocol_batches(dataset, episode, history))
                else:
                    client = HttpClient.create(
                        http, run.algorithm, params, dataset.n_features, args.max_exploratory
                    )
                with tqdm(
                    total=args.steps, desc=f"{run.dataset} {run.label} seed {run.seed}", leave=False
                ) as bar:
                    record = run_episode(
                        client,
                        dataset,
                        run.baseline,
                        episode,
                        on_batch=lambda _: bar.update(),
                        schedule=schedule,
                        history=history,
                    )
                extra = controlled.results() if controls.active else {}
                yield run_record(run, "http", record, server_policy=client.name, **extra)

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
        try:
            records = collect(replay(args, url), n_runs, out)
        except ControlsError as error:  # a control that cannot apply: a message, no traceback
            raise SystemExit(f"plot-sim: error: {error}") from None
    command = (
        command_line("replay", words)
        if argv is not None
        else shlex.join(["plot-sim", *sys.argv[1:]])
    )
    write_report(records, out, "Replay over HTTP", command)
    print((out / "summary.md").read_text())
    return records if argv is not None else None
