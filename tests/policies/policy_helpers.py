"""Small, fast hyper-parameters for the policies' behaviour tests.

Imported by its bare name (``from policy_helpers import SMALL``), like ``tests/api/api_helpers``:
a test module cannot import ``conftest`` (plain ``pytest`` does not put the repository root on
``sys.path``, and a conftest is not meant to be imported as a module).
"""

from __future__ import annotations

from typing import Any

from service.policies import POLICIES

SMALL: dict[str, Any] = {"steps": 10, "hidden": 8}  # fast policies for behaviour tests
SMALL_BY_ALGORITHM: dict[str, dict[str, Any]] = {name: dict(SMALL) for name in POLICIES} | {
    "plot": {**SMALL, "clone_steps": 20, "epsilon": 0.5},
}
