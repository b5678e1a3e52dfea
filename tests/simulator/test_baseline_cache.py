"""The full-data baseline is fitted once per data set, settings and code, then read from disk."""

from __future__ import annotations

import numpy as np

from simulator.baseline import cached_baseline, fit_baseline
from simulator.datasets import load_dataset


def test_a_cached_baseline_equals_a_fresh_fit(tmp_path):
    dataset = load_dataset("xor", seed=0)
    fitted = fit_baseline(dataset, steps=300)
    first = cached_baseline(dataset, 300, tmp_path)
    second = cached_baseline(dataset, 300, tmp_path)
    assert (first.source, second.source) == ("fit", "cache")
    for baseline in (first, second):
        np.testing.assert_array_equal(baseline.accept, fitted.accept)
        assert baseline.accuracy == fitted.accuracy
    (stored,) = (tmp_path / "baselines").iterdir()
    assert stored.suffix == ".npz"


def test_the_key_holds_the_data_and_the_settings(tmp_path):
    xor = load_dataset("xor", seed=0)
    cached_baseline(xor, 300, tmp_path)
    assert cached_baseline(xor, 301, tmp_path).source == "fit"  # other steps
    assert cached_baseline(load_dataset("xor", seed=1), 300, tmp_path).source == "fit"  # content
    assert cached_baseline(xor, 300, tmp_path, seed=1).source == "fit"
    assert len(list((tmp_path / "baselines").iterdir())) == 4
    assert cached_baseline(xor, 300, "off").source == "fit"


def test_an_unreadable_cache_file_is_refitted(tmp_path):
    xor = load_dataset("xor", seed=0)
    cached_baseline(xor, 200, tmp_path)
    (stored,) = (tmp_path / "baselines").iterdir()
    stored.write_bytes(b"not a numpy file")
    again = cached_baseline(xor, 200, tmp_path)
    assert again.source == "fit"
    np.testing.assert_array_equal(again.accept, fit_baseline(xor, steps=200).accept)
    assert cached_baseline(xor, 200, tmp_path).source == "cache"


def test_the_experiment_uses_the_cache(tmp_path):
    from simulator import experiment

    flags = ["--datasets", "synthetic", "--policies", "greedy", "--seeds", "1", "--steps", "3"]
    flags += ["--baseline-steps", "200", "--workers", "1", "--param", "steps=5"]
    flags += ["--baseline-cache", str(tmp_path / "cache")]
    first = experiment.main([*flags, "--out", str(tmp_path / "a")])
    (stored,) = (tmp_path / "cache" / "baselines").iterdir()
    written = stored.stat().st_mtime_ns
    second = experiment.main([*flags, "--out", str(tmp_path / "b")])
    assert stored.stat().st_mtime_ns == written  # read, not refitted and rewritten
    assert first[0]["regret_curve"] == second[0]["regret_curve"]
    assert first[0]["baseline_accuracy"] == second[0]["baseline_accuracy"]
