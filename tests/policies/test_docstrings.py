"""The runnable examples in the policies' docstrings are tests too."""

import doctest
import importlib

import pytest

MODULES = [
    "network",
    "trainer",
    "buffer",
    "greedy",
    "egreedy",
    "neuralucb",
    "neural_linucb",
    "plot",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name):
    module = importlib.import_module(f"service.policies.{name}")
    failures, attempted = doctest.testmod(module, raise_on_error=False, verbose=False)
    assert attempted > 0 and failures == 0
