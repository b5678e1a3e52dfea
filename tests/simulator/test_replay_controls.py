"""The replay drives the lending controls (issue 10, item 6, and its first target): a rule on a
raw field, an expected-loss budget and a monitored non-input field on Adult, checked against the
server's audit records; shadow mode beside the incumbent; the flags' errors. Every replay here
talks HTTP to a real ``plot-server`` subprocess."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from shared_data import SHARED, needs_shared

from simulator import replay
from simulator.cli_args import parse_args
from simulator.datasets import load_dataset
from simulator.incumbent import build_history
from simulator.replay import ControlledClient, ReplayArgs
from simulator.server import spawn_server

AGE_RULE = [{"name": "adult", "field": "age", "op": ">=", "value": 25}]
MAX_LOSS, WINDOW = 3.0, 4


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> Iterator[str]:
    folder = tmp_path_factory.mktemp("controls-server")
    with spawn_server(f"sqlite:///{folder / 'replay.db'}") as spawned:
        yield spawned.url


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("baselines"))


@pytest.fixture
def shared_data(monkeypatch):
    monkeypatch.setenv("PLOT_DATA_DIR", str(SHARED))


@pytest.fixture
def batches(monkeypatch) -> list[dict[str, Any]]:
    """Every decide the controlled client makes: the data set rows, the ids, the decisions."""
    seen: list[dict[str, Any]] = []
    decide = ControlledClient.decide

    def recording(self, X):
        rows = self._rows
        ids, decisions = decide(self, X)
        seen.append({"rows": rows, "X": X, "ids": ids, "decisions": decisions, "client": self})
        return ids, decisions

    monkeypatch.setattr(ControlledClient, "decide", recording)
    return seen


def flags(server: str, cache: str, out: Path, *more: str) -> list[str]:
    return [
        "--url",
        server,
        "--seeds",
        "1",
        "--batch",
        "32",
        "--baseline-steps",
        "200",
        "--baseline-cache",
        cache,
        "--out",
        str(out),
        *more,
    ]


def audit(server: str, batches: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    """The server's audit record of every decision, batch by batch."""
    with httpx.Client(base_url=server, timeout=60) as http:
        return [[http.get(f"/v1/decisions/{i}").json() for i in b["ids"]] for b in batches]


@needs_shared
def test_adult_replay_keeps_the_rule_the_budget_and_the_group_table(
    server, cache, tmp_path, shared_data, batches
):
    """The issue's target: age >= 25, an expected-loss budget, sex monitored as a non-input."""
    rules = tmp_path / "rules.json"
    rules.write_text(json.dumps(AGE_RULE))
    budget = f"max_expected_loss={MAX_LOSS},window_batches={WINDOW}"
    words = flags(server, cache, tmp_path / "out", "--dataset", "adult", "--policy", "plot")
    words += ["--steps", "25", "--rules", str(rules), "--exploration-budget", budget]
    words += ["--monitor", "sex", "--monitor", "age", "--monitor-edges", "age=25"]
    (record,) = replay.main(words)
    assert len(batches) == 25
    records = audit(server, batches)
    flat = [r for batch in records for r in batch]
    assert len(flat) == 25 * 32 and all(r["policy"] == record["server_policy"] for r in flat)
    dataset = load_dataset("adult", data_dir=SHARED)
    # the applicants as stored are the data set's rows: raw age and sex beside x0..x107, and
    # the model saw exactly the encoded vector (sex is not one of its inputs)
    for b, batch in zip(batches, records, strict=True):
        for row, r in zip(b["rows"], batch, strict=True):
            assert r["applicant"]["age"] == dataset.raw["age"][row]
            assert r["applicant"]["sex"] == dataset.raw["sex"][row]
            assert r["features"] == dataset.X[row].tolist()
    policy = httpx.get(f"{server}/v1/policies/{record['server_policy']}").json()
    assert policy["features"] == dataset.n_features == 108
    assert {f["name"]: f.get("input", True) for f in policy["schema"]["fields"]}["sex"] is False

    # 0 accepts that break the rule; every young applicant rejected by it
    young = [r for r in flat if r["applicant"]["age"] < 25]
    assert len(young) > 20
    assert all(not r["accept"] and r["rule"] == "adult" for r in young)
    assert all(r["rule"] is None for r in flat if r["applicant"]["age"] >= 25)
    assert record["rule_rejects"] == len(young)
    ages = {g["value"]: g for g in record["groups"]["age"]}
    assert ages["[-inf, 25)"]["decisions"] == len(young) and ages["[-inf, 25)"]["accepted"] == 0

    # exploration spend, from the audit records, within the budget in every window of batches
    spend = [
        [1.0 - r["p_base"] for r in batch if r["accept"] and r["exploratory"]] for batch in records
    ]
    for end in range(len(spend)):
        window = [loss for losses in spend[max(0, end - WINDOW + 1) : end + 1] for loss in losses]
        assert sum(window) <= MAX_LOSS + 1e-9
    # it binds: the cold start (p_base 0.5) would lend to every one of its 25+ applicants
    assert sum(r["rule"] is None for r in records[0]) > MAX_LOSS / 0.5
    assert len(spend[0]) == MAX_LOSS / 0.5
    assert sum(map(len, spend[1:])) > 0  # and the policy explores after it
    assert record["exploration"]["max_window_expected_loss"] <= MAX_LOSS + 1e-9
    assert record["exploration"]["window_batches"] == WINDOW

    # the group table of sex equals the counts of the audit records
    table = {g["value"]: g for g in record["groups"]["sex"]}
    assert set(table) == {"Female", "Male"}
    for sex, group in table.items():
        mine = [r for r in flat if r["applicant"]["sex"] == sex]
        with_outcome = [r for r in mine if r["outcome"] is not None]
        assert group["decisions"] == len(mine)
        assert group["accepted"] == sum(r["accept"] for r in mine)
        assert group["exploratory_accepts"] == sum(r["accept"] and r["exploratory"] for r in mine)
        assert group["outcomes"] == len(with_outcome) > 0
        assert group["repaid"] == sum(r["outcome"]["repaid"] for r in with_outcome)

    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "| adult | plot | 0 | sex | Female |" in summary
    assert f"| adult | plot | 0 | {len(young)} | max_expected_loss=3.0" in summary
    saved = json.loads((tmp_path / "out" / "results.jsonl").read_text())
    assert saved["groups"] == record["groups"] and saved["controls"]["applicants"] == "schema"


@needs_shared
def test_a_schema_replay_decides_as_the_vector_replay(server, cache, tmp_path, shared_data):
    """The encoded columns as fields x<i> (mean 0, std 1) give the model the same vectors: a
    monitored field alone changes no decision."""
    common = ["--dataset", "adult", "--policy", "plot", "--steps", "12"]
    common += ["--param", "steps=30", "--param", "clone_steps=60", "--delay", "fixed:2"]
    (plain,) = replay.main(flags(server, cache, tmp_path / "plain", *common))
    (monitored,) = replay.main(flags(server, cache, tmp_path / "mon", *common, "--monitor", "race"))
    assert "controls" not in plain and monitored["controls"]["applicants"] == "schema"
    for key in ("regret_curve", "reward_curve", "exploratory_accepts", "pseudo_labelled_pos"):
        assert plain[key] == monitored[key], key
    assert sum(g["decisions"] for g in monitored["groups"]["race"]) == 12 * 32


@pytest.mark.parametrize("segment", [False, True])
def test_shadow_replay_lends_as_the_incumbent(server, cache, tmp_path, batches, segment):
    """The loans are the incumbent's; a segment incumbent's too, and then none outside it."""
    steps, history = 15, 300
    words = flags(server, cache, tmp_path / "out", "--dataset", "synthetic", "--policy", "plot")
    words += ["--steps", str(steps), "--param", "steps=20", "--param", "clone_steps=40"]
    words += ["--shadow", "incumbent", "--start", "incumbent", "--history", str(history)]
    (record,) = replay.main([*words, "--incumbent-segment"] if segment else words)
    dataset = load_dataset("synthetic")
    book = build_history(dataset, 0, history, 0.3, segment=segment)
    incumbent = book.incumbent
    records = audit(server, batches)
    policy_accepts, reward = [], 0.0
    for b, batch in zip(batches, records, strict=True):
        lends = incumbent.accepts(dataset.X[b["rows"]])
        np.testing.assert_array_equal(b["decisions"].accept, lends)
        assert [r["accept"] for r in batch] == lends.tolist()
        assert not b["decisions"].exploratory.any()
        would = np.array([r["policy_accept"] for r in batch], bool)
        policy_accepts += would.tolist()
        reward += float((would * (2.0 * dataset.y[b["rows"]] - 1.0)).sum())
    accepts = [r["accept"] for batch in records for r in batch]
    agreed = sum(a == w for a, w in zip(accepts, policy_accepts, strict=True))
    assert 0 < agreed < len(accepts)  # the policy decides otherwise, and the incumbent lends
    shadow = record["shadow"]
    assert shadow["decisions"] == steps * 32
    assert shadow["agreement"] == pytest.approx(agreed / len(accepts))
    assert record["shadow_policy_reward"] == pytest.approx(reward)
    assert record["reward"] == record["incumbent_reward"]  # the loans made are the incumbent's
    policy = httpx.get(f"{server}/v1/policies/{record['server_policy']}").json()
    assert policy["mode"] == "shadow" and policy["stats"]["history"] == len(book.accepted)
    assert len(book.accepted) == 90 if not segment else 0 < len(book.accepted) < 90
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert f"| {steps * 32} | {shadow['agreement']:.3f} |" in summary


@pytest.mark.parametrize(
    ("words", "message"),
    [
        (["--exploration-budget", "max_loss=1"], "unknown key 'max_loss'"),
        (["--exploration-budget", "max_accepts=-1"], "max_accepts must be finite and >= 0"),
        (["--exploration-budget", "window_batches=0"], "window_batches must be >= 1"),
        (["--exploration-budget", "max_expected_loss=lots"], "must be a number"),
        (["--exploration-budget", "max_accepts=1.5"], "max_accepts must be an integer"),
        (["--exploration-budget", "max_accepts"], "is not key=value"),
        (["--shadow", "champion"], "must be one of incumbent"),
        (["--monitor-edges", "age=40,25"], "strictly ascending"),
        (["--monitor-edges", "age"], "is not FIELD=E1,E2"),
    ],
)
def test_bad_flag_values_are_usage_errors(words, message, capsys):
    with pytest.raises(SystemExit) as exited:
        parse_args(ReplayArgs, words, prog="plot-sim")
    assert exited.value.code == 2
    error = capsys.readouterr().err
    assert f"argument {words[0]}: " in error and message in error


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (None, "cannot read"),
        ("[{", "is not JSON"),
        ('{"name": "adult"}', "must hold a non-empty JSON list of rules"),
        ("[]", "must hold a non-empty JSON list of rules"),
        ('[{"name": "a", "field": "age", "op": ">="}]', "rule 0: lacks value"),
        ('[{"name": "a", "field": "age", "op": "~", "value": 1}]', "unknown op '~'"),
        ('[{"name": "a", "feature": 0, "op": ">", "value": 1}]', "name a 'field'"),
        ('[{"name": "a", "field": "age", "op": ">", "value": 1, "x": 2}]', "unknown keys x"),
    ],
)
def test_a_bad_rules_file_is_a_usage_error(text, message, tmp_path, capsys):
    path = tmp_path / "rules.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(SystemExit) as exited:
        parse_args(ReplayArgs, ["--rules", str(path)], prog="plot-sim")
    assert exited.value.code == 2
    error = capsys.readouterr().err
    assert "argument --rules: " in error and message in error
    parsed = parse_args(ReplayArgs, ["--rules", _write(tmp_path, AGE_RULE)], prog="plot-sim")
    assert parsed.rules == AGE_RULE


def _write(folder: Path, rules: list[dict[str, Any]]) -> str:
    path = folder / "good.json"
    path.write_text(json.dumps(rules))
    return str(path)


@pytest.mark.parametrize(
    ("rule", "monitor", "message"),
    [
        (
            {"name": "tall", "field": "height", "op": ">", "value": 1},
            [],
            "--rules (rule 'tall'): synthetic has no field 'height'; its raw columns: none",
        ),
        (None, ["sex"], "--monitor: synthetic has no field 'sex'"),
        (
            {"name": "big", "field": "x0", "op": ">", "value": "big"},
            [],
            "the server refused the policy's controls: body.rules.0.value",
        ),
    ],
)
def test_a_control_the_replay_cannot_apply_is_a_clear_message(
    rule, monitor, message, server, cache, tmp_path
):
    words = flags(server, cache, tmp_path / "out", "--dataset", "synthetic", "--steps", "2")
    words += ["--policy", "greedy", "--param", "steps=5"]
    if rule is not None:
        words += ["--rules", _write(tmp_path, [rule])]
    for field in monitor:
        words += ["--monitor", field]
    with pytest.raises(SystemExit) as exited:
        replay.main(words)
    said = str(exited.value.code)
    assert said.startswith("plot-sim: error: ") and message in said and "\n" not in said
