"""Vowpal Wabbit contextual bandits as lending policies: the adapter the ``vw_*`` policies share.

The bank-loan problem as a contextual bandit with action-dependent features (``--cb_explore_adf``):
each applicant is one multi-line example with two actions, accept (action 0) and reject
(action 1), and VW learns a cost per action, ``cost = -reward``::

    shared |s f0:x_0 f1:x_1 ...     the applicant's features (zeros left out)
    |a accept                       action 0: cost -1 if repaid, +1 if defaulted
    |a reject                       action 1: cost 0, always

``-q sa`` (``interactions="sa"``) crosses the applicant's features with the action's indicator,
so each action gets its own weight on every feature; the shared features' own linear term and
VW's constant are common to both actions and cancel in the comparison.

Vowpal Wabbit is an optional dependency (``pip install '.[peers]'``, ``vowpalwabbit==9.11.9``); it
is imported when a policy is built, never at import time.
"""

from __future__ import annotations

import importlib
from abc import abstractmethod
from collections import defaultdict, deque
from typing import Any, ClassVar

import numpy as np

from service.policies.base import Decisions, Policy, checked_labels, checked_rows, row_keys

ACCEPT, REJECT = 0, 1
_NAMESPACES = {"s", "a"}  # shared (applicant) and action


def _vowpalwabbit() -> Any:
    try:
        return importlib.import_module("vowpalwabbit")
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "the vw_* policies need Vowpal Wabbit: pip install 'plot-lending[peers]' "
            "(vowpalwabbit==9.11.9)"
        ) from error


class VWPolicy(Policy):
    """A lending policy backed by a Vowpal Wabbit ``--cb_explore_adf`` learner.

    A :class:`~service.policies.base.Policy` (``decide(X) -> Decisions``, ``learn(X, y)``, so it
    goes wherever the project's policies go), but VW is the model: ``Policy.__init__`` is not
    called, so no MLP, trainer or buffer is built, and every public method of ``Policy`` is
    overridden here. Subclasses give only the exploration arguments (``--squarecb ...``,
    ``--epsilon ...``).

    How a batch is decided, and how each decision is learnt:

    1. Until the first outcome is learnt the batch is accepted whole (the protocol's cold start,
       shared/docs/PROTOCOL.md), each accept logged with propensity 1: it was certain.
    2. Otherwise VW predicts every row of the batch first (one model for the whole batch): its
       PMF over (accept, reject) and its cost estimates ``c_accept``, ``c_reject``.
    3. The action is drawn from the PMF with the policy's own seeded generator (one uniform per
       row, ``accept = u < pmf[accept]``), so runs are reproducible; VW is seeded too
       (``--random_seed``).
    4. A reject's cost (0) is known at once, so each reject is learnt right there, with the
       propensity the PMF gave it: the usual contextual-bandit update for the chosen action. It
       never uses the applicant's label, which a reject does not reveal.
    5. An accept's propensity waits, keyed by the row's bytes (float32), until ``learn`` brings
       its outcome (late, in any order); it is then learnt with cost ``-1`` (repaid) or ``+1``
       (defaulted) and that propensity. Identical rows pending at once are paired first in, first
       out (they are the same context, so only which of their propensities goes with which
       label can differ). A row ``learn`` receives that the policy never accepted (an imported
       loan book, an incumbent's history) is learnt as logged by a deterministic rule:
       propensity 1.

    ``Decisions``: ``p_decide`` is the PMF's probability of accepting, the probability this
    decision was drawn with; ``p_base = clip((1 + c_reject - c_accept) / 2, 0, 1)``, VW's greedy
    estimate of the repayment probability (reward ``2p - 1`` against 0), which is >= 0.5 exactly
    when VW's greedy action is accept; ``exploratory`` marks accepts VW's greedy action would
    have rejected; ``pseudo_labelled`` is all False.

    These policies cannot checkpoint (``state_dict`` raises): they run in process (the simulator)
    and are not served; the registry keeps them in ``PEERS``, apart from the servable
    ``POLICIES``.

    Parameters
    ----------
    n_features
        Input dimension.
    learning_rate
        VW's ``-l`` (its default, 0.5; VW's default adaptive, normalized, invariant updates).
    power_t
        VW's ``--power_t``, the learning-rate decay exponent (its default, 0.5).
    interactions
        Space-separated namespace pairs for ``-q``, over ``s`` (applicant) and ``a`` (action);
        ``"sa"`` gives each action its own weights.
    seed
        Seeds the generator that draws the actions, and VW's ``--random_seed``.
    """

    checkpointable: ClassVar[bool] = False

    def __init__(
        self,
        n_features: int,
        learning_rate: float = 0.5,
        power_t: float = 0.5,
        interactions: str = "sa",
        seed: int = 0,
    ):
        if n_features < 1:
            raise ValueError(f"n_features must be >= 1, got {n_features}")
        if not learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {learning_rate}")
        if not power_t >= 0:
            raise ValueError(f"power_t must be >= 0, got {power_t}")
        pairs = interactions.split()
        if any(len(p) != 2 or not set(p) <= _NAMESPACES for p in pairs):
            raise ValueError(
                f"interactions must be space-separated pairs over 's' and 'a', got {interactions!r}"
            )
        self.n_features = n_features
        self.learning_rate = learning_rate
        self.power_t = power_t
        self.interactions = interactions
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self._names = [f"f{i}" for i in range(n_features)]
        self._pending: defaultdict[bytes, deque[float]] = defaultdict(deque)
        self._n_labelled = 0
        self._n_updates = 0
        self._n_batches = 0
        # Policy.__init__ is not called on purpose: it would build the MLP, trainer and buffer
        self._vw = _vowpalwabbit().Workspace(self.vw_arguments())

    # -- what a subclass says ------------------------------------------------------------------
    @abstractmethod
    def _exploration_arguments(self) -> str:
        """VW's exploration arguments, e.g. ``"--squarecb --gamma_scale 10.0"``."""

    def vw_arguments(self) -> str:
        """The command line the VW workspace is built with."""
        quadratic = " ".join(f"-q {pair}" for pair in self.interactions.split())
        return (
            f"--cb_explore_adf {self._exploration_arguments()} "
            f"-l {float(self.learning_rate)!r} --power_t {float(self.power_t)!r} {quadratic} "
            f"--random_seed {int(self.seed)} --quiet"
        ).replace("  ", " ")

    # -- the interface -------------------------------------------------------------------------
    def _decide(self, X: Any) -> Decisions:
        raise NotImplementedError("VWPolicy decides in decide(): there is no base MLP")

    def decide(self, X: Any) -> Decisions:
        """Accept or reject each row of ``X`` (steps 1-5 above)."""
        rows = self._as_rows(X)
        n = len(rows)
        self._n_batches += 1
        if self._n_labelled == 0:
            for key in row_keys(rows):
                self._pending[key].append(1.0)
            yes = np.ones(n, bool)
            # as Decisions.accept_all, but p_decide is 1: accepted for certain, as logged
            return Decisions(yes, np.full(n, 0.5), np.ones(n), yes.copy(), np.zeros(n, bool))
        p_accept, p_base = self._predict(rows)
        accept = self._rng.random(n) < p_accept
        for row, key, accepted, p in zip(rows, row_keys(rows), accept, p_accept, strict=True):
            if accepted:
                self._pending[key].append(float(p))
            else:
                self._update(row, REJECT, 0.0, 1.0 - float(p))
        return Decisions(
            accept=accept,
            p_base=p_base,
            p_decide=p_accept,
            exploratory=accept & (p_base < 0.5),
            pseudo_labelled=np.zeros(n, bool),
        )

    def learn(self, X: Any, y: Any) -> None:
        """Learn the outcomes (``y = 1`` repaid) of accepted applicants, in any order."""
        rows = self._as_rows(X)
        labels = checked_labels(y, len(rows)).numpy()
        for row, key, label in zip(rows, row_keys(rows), labels, strict=True):
            waiting = self._pending.get(key)
            propensity = waiting.popleft() if waiting else 1.0
            if waiting is not None and not waiting:
                del self._pending[key]
            self._update(row, ACCEPT, -1.0 if label else 1.0, propensity)
            self._n_labelled += 1

    def predict_proba(self, X: Any) -> np.ndarray:
        """VW's greedy repayment estimate ``p_base`` for each row (learns nothing)."""
        return self._predict(self._as_rows(X))[1]

    @property
    def n_labelled(self) -> int:
        """Outcomes learnt."""
        return self._n_labelled

    @property
    def model_version(self) -> int:
        """VW updates so far: outcomes plus rejects."""
        return self._n_updates

    @property
    def n_pending(self) -> int:
        """Accepts whose outcome has not been learnt yet."""
        return sum(len(q) for q in self._pending.values())

    def close(self) -> None:
        """Finish the VW workspace (frees it; the policy cannot be used afterwards)."""
        self._vw.finish()

    # -- checkpoints: not supported ------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        raise NotImplementedError(
            f"{type(self).__name__} cannot checkpoint: the vw_* policies run in process only "
            "and are not served"
        )

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.state_dict()

    def restore_labelled(self, X: Any, y: Any) -> None:
        self.state_dict()

    # -- VW ------------------------------------------------------------------------------------
    def _lines(self, row: np.ndarray, label: tuple[int, float, float] | None = None) -> list[str]:
        shared = " ".join(f"{self._names[i]}:{row[i]:.9g}" for i in np.flatnonzero(row))
        actions = ["|a accept", "|a reject"]
        if label is not None:
            action, cost, propensity = label
            actions[action] = f"{action}:{cost!r}:{propensity!r} {actions[action]}"
        return [f"shared |s {shared}", *actions]

    def _predict(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """PMF's accept probability and ``p_base`` per row."""
        p_accept, p_base = np.empty(len(rows)), np.empty(len(rows))
        for i, row in enumerate(rows):
            examples = self._vw.parse(self._lines(row))
            pmf = self._vw.predict(examples)
            c_accept = float(examples[1 + ACCEPT].get_partial_prediction())
            c_reject = float(examples[1 + REJECT].get_partial_prediction())
            self._vw.finish_example(examples)
            p_accept[i] = float(pmf[ACCEPT])
            p_base[i] = min(max((1.0 + c_reject - c_accept) / 2.0, 0.0), 1.0)
        return p_accept, p_base

    def _update(self, row: np.ndarray, action: int, cost: float, propensity: float) -> None:
        self._vw.learn(self._lines(row, (action, cost, propensity)))
        self._n_updates += 1

    def _as_rows(self, X: Any) -> np.ndarray:
        return np.ascontiguousarray(checked_rows(X, self.n_features).numpy())
