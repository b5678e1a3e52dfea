"""What every policy is: ``decide(X) -> Decisions`` and ``learn(X, y)``, with the shared parts."""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from service.policies.buffer import LabelledBuffer
from service.policies.network import MLP
from service.policies.trainer import Trainer


@dataclass(frozen=True)
class Decisions:
    """One batch's decisions, one entry per applicant, in the order given.

    Attributes
    ----------
    accept
        Lend (True) or not.
    p_base
        The base model's probability of repayment, ``sigmoid(f_base(x))`` (0.5 before any data).
    p_decide
        The probability the decision was taken on (``accept == p_decide >= 0.5``, except for
        cold-start accepts and epsilon-greedy coin accepts, which take no model into account).
    exploratory
        Accepted although the base model would reject: optimism, a bonus or a coin lent.
    pseudo_labelled
        PLOT only: the point was given a positive pseudo-label (its coin came up and the base
        model rejected it). All False for the other policies.
    """

    accept: np.ndarray
    p_base: np.ndarray
    p_decide: np.ndarray
    exploratory: np.ndarray
    pseudo_labelled: np.ndarray

    def __len__(self) -> int:
        return len(self.accept)

    @classmethod
    def from_logits(
        cls,
        base_logits: torch.Tensor,
        decide_logits: torch.Tensor,
        pseudo_labelled: torch.Tensor | None = None,
    ) -> Decisions:
        """Accept iff the deciding logit is >= 0; exploratory iff the base logit is < 0."""
        accept = (decide_logits >= 0).numpy()
        base_rejects = (base_logits < 0).numpy()
        pseudo = np.zeros(len(accept), bool) if pseudo_labelled is None else pseudo_labelled
        return cls(
            accept=accept,
            p_base=torch.sigmoid(base_logits).numpy().astype(np.float64),
            p_decide=torch.sigmoid(decide_logits).numpy().astype(np.float64),
            exploratory=accept & base_rejects,
            pseudo_labelled=np.asarray(pseudo, bool),
        )

    @classmethod
    def accept_all(cls, n: int) -> Decisions:
        """The cold start: with no labelled data there is no model to ask, so lend to all."""
        half, yes = np.full(n, 0.5), np.ones(n, bool)
        return cls(yes, half, half.copy(), yes.copy(), np.zeros(n, bool))


def limit_exploration(decisions: Decisions, max_exploratory: int | None) -> Decisions:
    """Keep at most ``max_exploratory`` exploratory accepts: those with the highest ``p_decide``.

    The others become rejects. A lender's cap on how many loans it grants only to learn.
    """
    explore = np.flatnonzero(decisions.exploratory)
    if max_exploratory is None or len(explore) <= max_exploratory:
        return decisions
    order = np.argsort(-decisions.p_decide[explore], kind="stable")
    dropped = explore[order[max_exploratory:]]
    accept, exploratory = decisions.accept.copy(), decisions.exploratory.copy()
    accept[dropped] = False
    exploratory[dropped] = False
    return Decisions(
        accept, decisions.p_base, decisions.p_decide, exploratory, decisions.pseudo_labelled
    )


@dataclass(frozen=True)
class PostProcessing:
    """What a lender applies to a policy's decisions before acting on them.

    The server (from the policy's stored options) and the simulator's in-process client (from
    its flags) both go through :func:`post_process` with one of these, so a replay over HTTP and
    an in-process run cannot apply different steps. A new step is a field here and a line in
    :func:`post_process`.

    Attributes
    ----------
    max_exploratory
        At most this many exploratory accepts per batch (:func:`limit_exploration`); None: no
        cap.
    """

    max_exploratory: int | None = None


def post_process(decisions: Decisions, config: PostProcessing) -> Decisions:
    """The decisions a lender acts on: ``decisions`` after every step ``config`` asks for.

    Examples
    --------
    >>> decisions = Decisions.accept_all(3)
    >>> post_process(decisions, PostProcessing(max_exploratory=1)).accept.tolist()
    [True, False, False]
    >>> post_process(decisions, PostProcessing()) is decisions
    True
    """
    return limit_exploration(decisions, config.max_exploratory)


def checked_rows(X: np.ndarray | torch.Tensor, n_features: int) -> torch.Tensor:
    """The rows a policy decides or learns, checked.

    Why the finiteness: one NaN or infinity learnt makes every later fit's weights NaN, and the
    policy's decisions meaningless from then on, with no error anywhere (the API refuses such a
    number; this guards a policy used in process).

    Parameters
    ----------
    X
        ``(n, n_features)`` numbers: an array (any strides, a DataFrame's values), a tensor or
        nested sequences.
    n_features
        The policy's input width.

    Returns
    -------
    rows
        float32, ``(n, n_features)``; shares ``X``'s memory where it already is one.

    Raises
    ------
    ValueError
        For another shape, or a number that is not finite in float32 (NaN, an infinity, or
        beyond float32's range), naming its row and column.

    >>> checked_rows([[1.0, float("nan")]], 2)
    Traceback (most recent call last):
    ...
    ValueError: row 0, column 1: not a finite float32 (NaN, an infinity, or beyond 3.4e+38)
    """
    if isinstance(X, torch.Tensor):
        rows = X.detach().to(torch.float32)
    else:  # torch cannot view negative strides; a DataFrame is read as its values
        with np.errstate(over="ignore"):  # beyond float32 becomes inf, refused below
            array = np.ascontiguousarray(np.asarray(X, dtype=np.float32))
        rows = torch.from_numpy(array if array.flags.writeable else array.copy())
    if rows.ndim != 2 or rows.shape[1] != n_features:
        raise ValueError(f"expected shape (n, {n_features}), got {tuple(rows.shape)}")
    finite = torch.isfinite(rows)
    if not bool(finite.all()):
        row, column = (int(i) for i in (~finite).nonzero()[0])
        raise ValueError(
            f"row {row}, column {column}: not a finite float32 (NaN, an infinity, or beyond "
            f"{float(torch.finfo(torch.float32).max):.1e})"
        )
    return rows


def row_keys(rows: np.ndarray) -> list[bytes]:
    """Each row's exact float32 values as bytes: the key of one applicant, the same row the
    same key. ``-0.0`` is read as ``0.0``, which it equals (adding ``0.0`` does it), so a
    client's ``-0.0`` and ``0.0`` are one applicant.

    >>> a, b, c = row_keys(np.array([[-0.0, 1.5], [0.0, 1.5], [0.0, -1.5]], np.float32))
    >>> a == b != c
    True
    """
    return [row.tobytes() for row in np.asarray(rows, np.float32) + np.float32(0.0)]


def checked_labels(y: np.ndarray | torch.Tensor | Sequence[float], n_rows: int) -> torch.Tensor:
    """The outcomes a policy learns, checked: one 0 or 1 (1 = repaid) per row.

    Why: a label of another length would be broadcast over the rows (one label for a whole
    batch), and a value besides 0 and 1 is no outcome the loss can learn.

    Parameters
    ----------
    y
        One label per row (bools, integers or floats); a scalar for one row.
    n_rows
        How many rows they go with.

    Returns
    -------
    labels
        float32, ``(n_rows,)``.

    Raises
    ------
    ValueError
        For another count or shape, or a value besides 0 and 1 (the first few named).

    >>> checked_labels([1, 0, True], 3).tolist()
    [1.0, 0.0, 1.0]
    >>> checked_labels([1], 2)
    Traceback (most recent call last):
    ...
    ValueError: 2 rows but 1 labels
    """
    with np.errstate(over="ignore"):  # beyond float32 becomes inf, refused below
        values = np.asarray(y.detach() if isinstance(y, torch.Tensor) else y, dtype=np.float32)
    if values.ndim > 1:
        raise ValueError(f"labels must be one per row, got shape {values.shape}")
    labels = torch.from_numpy(values.reshape(-1))
    if len(labels) != n_rows:
        raise ValueError(f"{n_rows} rows but {len(labels)} labels")
    bad = ~((labels == 0) | (labels == 1))
    if bool(bad.any()):
        shown = ", ".join(f"{v:g}" for v in labels[bad][:5].tolist())
        raise ValueError(f"labels must be 0 or 1 (1 = repaid), got {shown} among them")
    return labels


class Policy(ABC):
    """Base class: a base MLP trained on the labelled buffer, then ``_decide`` on top of it.

    Every ``decide`` first trains the base model ``steps`` Adam steps on the labelled buffer
    (warm start: the weights carry over from the last call, so the cost per batch is constant in
    the buffer size), then asks the subclass how to decide. With an empty buffer the batch is
    accepted whole (paper, section 3: "During the very first time-step PLOT accepts all the
    points"), for every policy.

    Parameters
    ----------
    n_features
        Input dimension.
    hidden
        ReLU units in the hidden layer (40).
    lr
        Adam learning rate (0.01).
    steps
        Adam steps of the base model per batch (100).
    batch_size
        Minibatch size of those steps (32).
    seed
        Seeds the policy's private generator: initial weights, minibatches, coins.
    weight_decay
        Weight decay of the network's training (0: none, the authors' setting); see
        :class:`~service.policies.trainer.Trainer`.
    optimizer
        ``"adam"`` (the authors'), the decay an L2 penalty in Adam's gradient, or ``"adamw"``,
        decoupled weight decay; see :class:`~service.policies.trainer.Trainer`.
    """

    def __init__(
        self,
        n_features: int,
        hidden: int = 40,
        lr: float = 0.01,
        steps: int = 100,
        batch_size: int = 32,
        seed: int = 0,
        weight_decay: float = 0.0,
        optimizer: str = "adam",
    ):
        if not (math.isfinite(weight_decay) and weight_decay >= 0):
            raise ValueError(f"weight_decay must be a finite number >= 0, got {weight_decay}")
        self.n_features = n_features
        self.hidden = hidden
        self.lr = lr
        self.steps = steps
        self.batch_size = batch_size
        self.seed = seed
        self.weight_decay = weight_decay
        self.optimizer = optimizer
        self._rng = np.random.default_rng(seed)
        self._model = MLP(n_features, hidden, self._rng)
        self._trainer = self._trainer_with(weight_decay)
        self._buffer = LabelledBuffer(n_features)
        self._version = 0
        self._n_batches = 0
        self._n_decided = 0

    def _trainer_with(
        self,
        weight_decay: float,
        prior: float = 0.0,
        optimizer: str | None = None,
        decay_name: str = "weight_decay",
    ) -> Trainer:
        """A trainer with this policy's learning rate and minibatch, and this decay (and prior,
        and optimizer: the policy's own unless given); ``decay_name`` is the hyper-parameter
        the decay comes from, so that a refusal names it."""
        return Trainer(
            lr=self.lr,
            batch_size=self.batch_size,
            weight_decay=weight_decay,
            prior=prior,
            optimizer=self.optimizer if optimizer is None else optimizer,
            decay_name=decay_name,
        )

    # -- the interface -----------------------------------------------------------------------
    def decide(self, X: np.ndarray | torch.Tensor) -> Decisions:
        """Retrain on what has been learnt so far, then accept or reject each row of ``X``."""
        X = self._as_features(X)
        if self._buffer.n == 0:
            decisions = Decisions.accept_all(len(X))
        else:
            self._fit()
            self._version += 1
            decisions = self._decide(X)
        self._on_decided(X, decisions)
        self._n_batches += 1
        self._n_decided += len(X)
        return decisions

    def learn(self, X: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor) -> None:
        """Add outcomes of accepted applicants (``y = 1`` repaid); they count from the next
        ``decide`` on. Outcomes may come late and in any order."""
        X = self._as_features(X)
        labels = checked_labels(y, len(X))
        self._buffer.append(X, labels)
        self._on_learn(X, labels)

    def restore_labelled(self, X: np.ndarray | torch.Tensor, y: np.ndarray | torch.Tensor) -> None:
        """Put back rows whose effect is already in a loaded checkpoint (buffer only).

        After ``load_state_dict``, rows learnt before the checkpoint go through here and rows
        learnt after it through ``learn``, in their original order, which rebuilds exactly the
        state of a policy that never stopped.
        """
        X = self._as_features(X)
        self._buffer.append(X, checked_labels(y, len(X)))

    @property
    def model_version(self) -> int:
        """How many times the base model has been trained."""
        return self._version

    def predict_proba(self, X: np.ndarray | torch.Tensor) -> np.ndarray:
        """The base model's probability of repayment for each row."""
        return torch.sigmoid(self._model.logits(self._as_features(X))).numpy()

    def base_logits(self, X: np.ndarray | torch.Tensor) -> np.ndarray:
        """The base model's logit ``f(x)`` for each row (reasons compare these)."""
        return self._model.logits(self._as_features(X)).numpy().astype(np.float64)

    def occluded_base_logits(
        self, X: np.ndarray | torch.Tensor, reference: np.ndarray, groups: Sequence[Sequence[int]]
    ) -> np.ndarray:
        """``(n, len(groups))``: the base logit of each row with the columns of each group moved
        to ``reference`` (a rejection's reasons compare these with :meth:`base_logits`)."""
        return (
            self._model.occluded_logits(
                self._as_features(X), torch.as_tensor(reference, dtype=torch.float32), groups
            )
            .numpy()
            .astype(np.float64)
        )

    def labelled_mean(self) -> np.ndarray:
        """The mean of the labelled rows learnt so far (zeros before any)."""
        return self._buffer.mean()

    # -- for subclasses ------------------------------------------------------------------------
    def _fit(self) -> None:
        """Fit the base model: ``steps`` Adam steps on the labelled buffer (PLOT with
        ``l2_candidates`` fits several and picks one)."""
        self._fit_base_like(self._model, self._trainer)

    def _fit_base_like(self, net: MLP, trainer: Trainer) -> None:
        """Fit ``net`` with ``trainer`` as the base model is fitted: ``steps`` steps on the
        labelled buffer, minibatches from the policy's generator."""
        trainer.fit(net, self._buffer.X, self._buffer.y, self._buffer.rows(), self.steps, self._rng)

    @abstractmethod
    def _decide(self, X: torch.Tensor) -> Decisions:
        """Decide a batch, the base model having just been trained on a non-empty buffer."""

    def _on_decided(  # noqa: B027 - optional hook
        self, X: torch.Tensor, decisions: Decisions
    ) -> None:
        """Called after a batch was decided, with its checked rows (PLOT counts rejections)."""

    def _on_learn(self, X: torch.Tensor, y: torch.Tensor) -> None:  # noqa: B027 - optional hook
        """Called after labelled rows joined the buffer, checked, with their labels (UCB
        policies update their design; PLOT keeps its accounts)."""

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 - optional hook
        pass

    # -- checkpoints ---------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """The learned state, without the buffer (which is the data, stored elsewhere)."""
        return {
            "theta": self._model.theta.clone(),
            "rng": self._rng.bit_generator.state,
            "version": self._version,
            "n_batches": self._n_batches,
            "n_decided": self._n_decided,
            **self._extra_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._model.theta.copy_(state["theta"])
        self._rng.bit_generator.state = state["rng"]
        self._version = state["version"]
        self._n_batches = state["n_batches"]
        self._n_decided = state["n_decided"]
        self._load_extra_state(state)

    def _as_features(self, X: np.ndarray | torch.Tensor) -> torch.Tensor:
        return checked_rows(X, self.n_features)

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.hyper_parameters().items())
        return f"{type(self).__name__}({params})"

    def hyper_parameters(self) -> dict[str, Any]:
        """The ``__init__`` arguments, read back from the attributes of the same names."""
        names = [p for p in inspect.signature(type(self).__init__).parameters if p != "self"]
        return {name: getattr(self, name) for name in names}
