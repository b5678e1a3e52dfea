"""The replay over HTTP makes exactly the in-process runner's decisions (issue 4, item 3)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fastapi.testclient import TestClient

from service.core.config import Settings
from service.main import create_app
from service.policies import make_policy
from simulator.baseline import fit_baseline
from simulator.clients import LocalClient, RecordingClient
from simulator.datasets import load_dataset
from simulator.protocol import Episode, episode_history, run_episode
from simulator.replay import HttpClient

PARAMS = {"plot": {"steps": 20, "clone_steps": 40, "epsilon": 0.3}, "neuralucb": {"steps": 20}}


@pytest.fixture(scope="module")
def synthetic():
    dataset = load_dataset("synthetic", seed=0)
    return dataset, fit_baseline(dataset, steps=500)


@pytest.fixture
def single_threaded_torch():
    """The server trains with one torch thread (its default); the in-process side must too,
    since the thread count changes how float sums are rounded."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def http(tmp_path, single_threaded_torch):
    app = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'replay.db'}"))
    with TestClient(app) as client:
        yield client


def play_both(http, algorithm, params, dataset, baseline, episode, **create):
    """The same episode in process and over HTTP; both clients' decisions are compared."""
    policy = make_policy(algorithm, dataset.n_features, **params)
    local = RecordingClient(LocalClient(policy, max_exploratory=create.get("max_exploratory")))
    remote = RecordingClient(
        HttpClient.create(http, algorithm, params, dataset.n_features, **create)
    )
    local_record = run_episode(local, dataset, baseline, episode)
    remote_record = run_episode(remote, dataset, baseline, episode)
    for ours, theirs in zip(local.decisions, remote.decisions, strict=True):
        np.testing.assert_array_equal(ours.accept, theirs.accept)
        np.testing.assert_array_equal(ours.pseudo_labelled, theirs.pseudo_labelled)
        np.testing.assert_allclose(ours.p_decide, theirs.p_decide, rtol=0, atol=1e-12)
    return local, remote, local_record, remote_record


@pytest.mark.parametrize("algorithm", ["plot", "neuralucb"])
@pytest.mark.parametrize("delay", ["0", "geometric:3"])
def test_http_replay_makes_the_in_process_decisions(algorithm, delay, synthetic, http):
    dataset, baseline = synthetic
    episode = Episode(steps=25, batch=16, seed=3, delay=delay)
    params = {"seed": 3, **PARAMS[algorithm]}
    local, _, local_record, remote_record = play_both(
        http, algorithm, params, dataset, baseline, episode
    )
    for key in ("regret_curve", "reward", "pseudo_labelled_pos", "pseudo_labelled_neg"):
        assert local_record[key] == remote_record[key], key
    assert sum(d.accept.sum() for d in local.decisions) > 0


def test_http_replay_matches_with_an_exploration_budget(synthetic, http):
    dataset, baseline = synthetic
    episode = Episode(steps=15, batch=16, seed=1)
    params = {"seed": 1, **PARAMS["plot"], "epsilon": 0.8}
    _, remote, _, _ = play_both(http, "plot", params, dataset, baseline, episode, max_exploratory=1)
    assert all(d.exploratory.sum() <= 1 for d in remote.decisions)


@pytest.mark.parametrize("segment", [False, True])
@pytest.mark.parametrize("algorithm", ["plot", "greedy"])
def test_http_replay_matches_with_an_incumbent_start(algorithm, segment, http):
    """--start incumbent: the loan book goes through POST .../history, the same rows as the
    in-process runner's learn, so the two make the same decisions from batch 1 on; from a
    segment incumbent's book too."""
    dataset = load_dataset("xor", seed=0)
    baseline = fit_baseline(dataset, steps=300)
    seed = 4 if segment else 2  # seed 4's segment book holds both labels (41 of 76 repaid)
    episode = Episode(
        steps=12, batch=16, seed=seed, start="incumbent", history=500, incumbent_segment=segment
    )
    params = (
        {"seed": seed, **PARAMS["plot"]} if algorithm == "plot" else {"seed": seed, "steps": 20}
    )
    _, remote, local_record, remote_record = play_both(
        http, algorithm, params, dataset, baseline, episode
    )
    keys = ["regret_curve", "reward", "accept_rate_incumbent_rejects", "incumbent_reward"]
    for key in [*keys, "outside_segment_reward", "outside_segment_accept_rate_pos"]:
        assert local_record[key] == remote_record[key], key
    # no accept-all first batch: the first decide already used a trained model
    assert not remote.decisions[0].accept.all()
    assert 0 < remote.decisions[0].p_base.min() < 0.5 < remote.decisions[0].p_base.max()
    stats = http.get(f"/v1/policies/{remote.client.name}").json()["stats"]
    book = len(episode_history(dataset, episode).accepted)
    assert stats["history"] == remote_record["history_loans"] == book
    assert book == 150 if not segment else 0 < book < 150
    assert stats["decisions"] == 12 * 16
