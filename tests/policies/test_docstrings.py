"""The runnable examples in the docstrings are tests too.

``pytest`` runs them itself (``--doctest-modules`` over ``service`` and ``simulator``, see
pyproject.toml), so a new module's examples are collected without being listed anywhere. This
file only guards against losing them: each learning module below must keep at least one example.
"""

import doctest
import importlib

import pytest

DOCUMENTED = [
    "network",
    "trainer",
    "buffer",
    "design",
    "greedy",
    "egreedy",
    "neuralucb",
    "neural_linucb",
    "plot",
]


@pytest.mark.parametrize("name", DOCUMENTED)
def test_module_keeps_a_docstring_example(name):
    module = importlib.import_module(f"service.policies.{name}")
    examples = sum(len(test.examples) for test in doctest.DocTestFinder().find(module))
    assert examples > 0
