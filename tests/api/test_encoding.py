"""Schema policies: JSON objects in, one-hot categories and frozen numeric statistics."""

from __future__ import annotations

import numpy as np
from api_helpers import create_policy, decide, feedback

SCHEMA = {
    "fields": [
        {"name": "age", "type": "numeric"},
        {"name": "income", "type": "numeric", "mean": 1000.0, "std": 500.0},
        {"name": "job", "type": "categorical", "categories": ["admin", "services", "other"]},
        {"name": "loan amount", "type": "numeric"},
    ]
}


def _features(client, decision_id):
    return client.get(f"/v1/decisions/{decision_id}").json()["features"]


def test_objects_are_one_hot_encoded_and_standardised_with_frozen_statistics(open_app):
    first_batch = [
        {"age": 20, "income": 1500, "job": "services", "loan amount": 100},
        {"age": 40, "income": 500, "job": "other", "loan amount": 100},
        {"age": 60, "income": 1000, "job": "admin", "loan amount": 100},
    ]
    ages = np.array([20.0, 40.0, 60.0])
    age_mean, age_std = ages.mean(), ages.std()
    with open_app() as client:
        created = create_policy(client, "s", features=None, schema=SCHEMA)
        assert created["features"] == 6
        assert created["schema"]["fields"][0] == {"name": "age", "type": "numeric"}
        first = decide(client, first_batch, "s")
        expected = [
            [(20 - age_mean) / age_std, 1.0, 0.0, 1.0, 0.0, 0.0],
            [(40 - age_mean) / age_std, -1.0, 0.0, 0.0, 1.0, 0.0],
            [(60 - age_mean) / age_std, 0.0, 1.0, 0.0, 0.0, 0.0],
        ]
        for decision, row, sent in zip(first, expected, first_batch, strict=True):
            np.testing.assert_allclose(
                _features(client, decision["decision_id"]), row, rtol=1e-6, atol=1e-6
            )
            assert (
                client.get(f"/v1/decisions/{decision['decision_id']}").json()["applicant"] == sent
            )
        # the statistics are frozen and stored with the policy (a constant field: std 1)
        fields = client.get("/v1/policies/s").json()["schema"]["fields"]
        assert fields[0]["mean"] == age_mean and fields[0]["std"] == age_std
        assert fields[1]["mean"] == 1000.0 and fields[1]["std"] == 500.0
        assert fields[3] == {"name": "loan amount", "type": "numeric", "mean": 100.0, "std": 1.0}
        feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])
        # a later batch with other ages is scaled with the first batch's statistics
        later = decide(
            client, [{"age": 80, "income": 2000, "job": "admin", "loan amount": 300}], "s"
        )
        np.testing.assert_allclose(
            _features(client, later[0]["decision_id"]),
            [(80 - age_mean) / age_std, 2.0, 1.0, 0.0, 0.0, 200.0],
            rtol=1e-6,
        )
        assert later[0]["model_version"] == 1
    # and after a restart
    with open_app() as client:
        again = decide(
            client, [{"age": 80, "income": 2000, "job": "admin", "loan amount": 300}], "s"
        )
        np.testing.assert_allclose(
            _features(client, again[0]["decision_id"]),
            [(80 - age_mean) / age_std, 2.0, 1.0, 0.0, 0.0, 200.0],
            rtol=1e-6,
        )


def test_a_refused_first_batch_freezes_nothing(client):
    create_policy(client, "s", features=None, schema=SCHEMA)
    bad = [{"age": 20, "income": 1, "job": "pilot", "loan amount": 1}]
    assert client.post("/v1/policies/s/decide", json={"applicants": bad}).status_code == 422
    assert "mean" not in client.get("/v1/policies/s").json()["schema"]["fields"][0]
    decide(client, [{"age": 30, "income": 1, "job": "admin", "loan amount": 1}], "s")
    assert client.get("/v1/policies/s").json()["schema"]["fields"][0]["mean"] == 30.0
