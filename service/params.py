"""Hyper-parameter validation of a policy creation request, beside the request bodies
(:mod:`service.schemas`): the algorithm's ``__init__`` signature is the schema.

``PolicyCreate`` checks the body's shape; which ``params`` an algorithm takes, of what types and
within what bounds, depends on the algorithm, so it is checked here, with pydantic too, against
the constructor the policy registry names. Everything a decide could later fail on is refused
here, at creation: a policy once stored is decided with at every request, so a value that
breaks training (a log of a negative number, a float32 overflow, NaN weights) would break the
policy for good. And a policy that would cost too much per decide (training work, checkpoint
size) is refused against the server's settings.
"""

from __future__ import annotations

import inspect
import typing
from dataclasses import dataclass
from typing import Any

from pydantic import ConfigDict, ValidationError, create_model

from service.core.config import Settings
from service.core.errors import InvalidInput, Loc, Problem
from service.encoding import FiniteNumber
from service.policies import POLICIES, Policy, hyper_parameter_names, make_policy
from service.policies.errors import ParameterError
from service.policies.neural_linucb import NeuralLinUCB
from service.policies.neuralucb import NeuralUCB
from service.policies.plot import BOOTSTRAP_TRAININGS, COINS, L2_LADDERS, MARGIN_COUNTS, PLOT
from service.policies.trainer import OPTIMIZERS

PARAMS_LOC: Loc = ("body", "params")


@dataclass(frozen=True)
class Interval:
    """The values a numeric hyper-parameter may take; ``open_low`` excludes ``low`` itself."""

    low: float
    high: float
    open_low: bool = False
    open_high: bool = False

    def __contains__(self, value: float) -> bool:
        above = value > self.low if self.open_low else value >= self.low
        below = value < self.high if self.open_high else value <= self.high
        return above and below

    def __str__(self) -> str:
        return (
            f"{'(' if self.open_low else '['}{self.low:g}, {self.high:g}"
            f"{')' if self.open_high else ']'}"
        )


# The domain of every numeric hyper-parameter of service.policies, by name (a name means the same
# in every policy that takes it). Finite upper bounds everywhere: the network trains in float32,
# where 1e308 is infinity, and a size or step count bounds the work and memory of a decide.
# Why each bound that is not the parameter's mathematical domain:
# - lr <= 1, weight <= 1e6, weight decays <= 10, prior <= 1e4: Adam's moments are float32;
#   larger values overflow them and the weights become NaN for good (and lr > 1 is no rate);
# - clone_anchor in (0, 100]: a proximal pull toward the base weights (null: none, so 0 is not
#   a second spelling of it); at 100 the clone already stays within Adam's step size (lr) of its
#   base, so a larger pull buys nothing, and mu theta must stay far from float32's range;
# - tau in [0, 100]: a margin, exp(-tau) overflows below -709 (the theorem schedule's sigmoid);
# - delta in [1e-9, 1): a confidence; the schedule takes sqrt(log(6 t^2 ln t / delta)): beyond
#   delta ~ 59 that log is negative, and a delta of 1e-300 makes it infinite;
# - lam in [1e-6, 1e6]: NeuralUCB divides by its float32 design, 1e-300 is 0 there;
# - alpha, nu <= 1000: the bonus is added to a float32 logit (the paper's grid tops at 10);
# - horizon, seed: stored as JSON integers and used by numpy, so within a 64-bit integer;
# - l2_candidates <= 7: PLOT's ladder tops at weight_decay x 10^(K-2), which must stay <= 10 (the
#   constructor refuses more: 7 is the most a weight_decay of 1e-4 allows), and each
#   candidate is another base fit per decide.
# - bootstrap_members <= 16: each member is another base fit per decide and another network in
#   the checkpoint; 16 members already give the coin's probability in sixteenths;
#   bootstrap_prior <= 1000: a scale of float32 logits, as alpha and nu.
# - pseudo_draws <= 1000: copies of each pseudo row the clone's minibatches hold (memory: one
#   index per copy, up to max_batch x 1000); a row drawn 1000 times in a fit is memorised, so
#   more buys nothing;
# - margin_after <= 1e9: a number of labels, as horizon; more than any book holds means no margin;
# - loss_budget <= 1e6, loss_allowance <= 1e9: a share of the earnings and a sum of rewards,
#   kept in float64; a budget that large stops nothing once the other loans have earned, and an
#   allowance that large stops nothing at all, which null already says.
PARAM_DOMAINS: dict[str, Interval] = {
    "hidden": Interval(1, 4096),
    "batch_size": Interval(1, 4096),
    "steps": Interval(0, 100_000),
    "clone_steps": Interval(0, 100_000),
    "pseudo_draws": Interval(1, 1000),
    "margin_after": Interval(0, 1_000_000_000),
    "horizon": Interval(0, 1_000_000_000),
    "seed": Interval(0, 2**63 - 1),
    "lr": Interval(0, 1, open_low=True),
    "weight_decay": Interval(0, 10),
    "clone_weight_decay": Interval(0, 10),
    "screen_weight_decay": Interval(0, 10),
    "clone_anchor": Interval(0, 100, open_low=True),
    "prior": Interval(0, 10_000),
    "epsilon": Interval(0, 1),
    "epsilon_start": Interval(0, 1, open_low=True),
    "epsilon_end": Interval(0, 1, open_low=True),
    "weight": Interval(0, 1e6, open_low=True),
    "radius": Interval(0, 1e30, open_low=True),
    "margin": Interval(0, 1e6, open_low=True),
    "margin_rejected": Interval(0, 1e6, open_low=True),  # a second margin, as margin
    "tau": Interval(0, 100),
    "delta": Interval(1e-9, 1, open_high=True),
    "alpha": Interval(0, 1000),
    "nu": Interval(0, 1000),
    "lam": Interval(1e-6, 1e6),
    "gamma": Interval(0, 1e6, open_low=True),
    "l2_candidates": Interval(1, 7),
    "bootstrap_members": Interval(1, 16),
    "bootstrap_prior": Interval(0, 1000),
    "loss_budget": Interval(0, 1e6),
    "loss_allowance": Interval(0, 1e9),
}
# Where a name means something else in one family: PLOT's nu is a band of NeuralUCB widths
# (null: none), which must be positive; NeuralUCB's nu may be 0 (no bonus).
FAMILY_DOMAINS: dict[type[Policy], dict[str, Interval]] = {
    PLOT: {"nu": Interval(0, 1000, open_low=True)},
}
# The string hyper-parameters and their choices (the constructors refuse others too, but without
# naming the parameter).
PARAM_CHOICES: dict[str, tuple[str, ...]] = {
    "decide_with": ("clone", "selected", "band"),
    "weight_schedule": ("constant", "theorem"),
    "schedule": ("linear", "exponential"),
    "coin": COINS,
    "margin_count": MARGIN_COUNTS,
    "bootstrap_training": BOOTSTRAP_TRAININGS,
    "l2_score": ("log_loss", "reward"),
    "l2_ladder": L2_LADDERS,
    "optimizer": OPTIMIZERS,
}

# The training cost model, fitted to Trainer.fit on the development machine (2 shared cores, one
# torch thread): one Adam step on a minibatch of m rows of a d x h network takes about
# 4.1e-11 s x (d h (m + ADAM_ROWS) + STEP_WORK). d h m is the step's matrix products, ADAM_ROWS
# the Adam update of the d h weights (as many passes as 25 rows of products), STEP_WORK the fixed
# cost of a step's dozen torch calls (40 us, as much as a 1e6-unit product): without it a tiny
# network with 10^5 steps would look free and take seconds.
ADAM_ROWS = 25
STEP_WORK = 1_000_000


@dataclass(frozen=True)
class CostLimits:
    """The most a policy may cost per decide; from :class:`~service.core.config.Settings`."""

    max_training_work: float
    max_checkpoint_params: int

    @classmethod
    def from_settings(cls, settings: Settings) -> CostLimits:
        return cls(settings.max_training_work, settings.max_checkpoint_params)


def validate_params(
    algorithm: str,
    params: dict[str, Any],
    n_features: int | None = None,
    limits: CostLimits | None = None,
) -> dict[str, Any]:
    """Check hyper-parameters against the policy's ``__init__`` signature, types and domains,
    and the policy's cost per decide against ``limits``.

    Raises :class:`InvalidInput` naming ``["body", "params", name]`` for an unknown name, a
    value of the wrong type (strict: no bools for numbers, no NaN or infinities), out of its
    domain (:data:`PARAM_DOMAINS`, :data:`PARAM_CHOICES`), or, for every parameter the cost
    depends on, a policy whose :func:`training_work` or :func:`checkpoint_numbers` on
    ``n_features`` inputs exceeds ``limits`` (None: the limits of the environment's
    :class:`Settings`; no cost check without ``n_features``); for a rule the policy's
    constructor checks across parameters (:class:`ParameterError`), each of the rule's
    parameters that ``params`` sets; and ``["body", "params"]`` for anything else the
    constructor refuses.

    Examples
    --------
    >>> validate_params("greedy", {"hidden": 8})
    {'hidden': 8}
    >>> validate_params("greedy", {"hidden": 0})
    Traceback (most recent call last):
    ...
    service.core.errors.InvalidInput: ['body', 'params', 'hidden']: must be in [1, 4096]
    >>> validate_params("greedy", {"steps": 100_000}, 4096, CostLimits(2e10, 10**6))
    Traceback (most recent call last):
    ...
    service.core.errors.InvalidInput: ['body', 'params', 'steps']: ...
    """
    allowed = hyper_parameter_names(algorithm)
    unknown = [name for name in params if name not in allowed]
    if unknown:
        raise InvalidInput(
            [
                Problem(
                    (*PARAMS_LOC, name),
                    f"unknown parameter for {algorithm}; allowed: {allowed}",
                    "unknown_parameter",
                )
                for name in unknown
            ]
        )
    hints = typing.get_type_hints(POLICIES[algorithm].__init__)
    fields: dict[str, Any] = {}
    for name in allowed:
        # float parameters: finite numbers only (an unbounded PLOT radius is null, its default)
        fields[name] = (_finite(hints.get(name, Any)), None)
    model = create_model(f"{algorithm}_params", __config__=ConfigDict(strict=True), **fields)
    try:
        model.model_validate(params)
    except ValidationError as error:
        raise InvalidInput(
            [Problem((*PARAMS_LOC, *e["loc"]), e["msg"], e["type"]) for e in error.errors()]
        ) from None
    problems = [
        problem for name, value in params.items() if (problem := _domain(algorithm, name, value))
    ]
    if problems:
        raise InvalidInput(problems)
    if n_features is not None:
        _check_cost(algorithm, params, n_features, limits)
    try:
        make_policy(algorithm, 1, **params)
    except ParameterError as error:
        # a rule across parameters: name those of its fields the request set (the defaults
        # alone pass every rule, so at least one of them was set)
        named = [name for name in error.fields if name in params] or list(error.fields)
        raise InvalidInput(
            [Problem((*PARAMS_LOC, name), str(error), "invalid_parameters") for name in named]
        ) from None
    except (ValueError, TypeError) as error:
        raise InvalidInput(Problem(PARAMS_LOC, str(error), "invalid_parameters")) from None
    return dict(params)


def _domain(algorithm: str, name: str, value: Any) -> Problem | None:
    """What is wrong with ``value`` as ``name`` (already of the right type), or None."""
    if value is None:  # the parameters that take None (PLOT's radius, margin...) mean "unset"
        return None
    loc = (*PARAMS_LOC, name)
    if isinstance(value, str):
        choices = PARAM_CHOICES.get(name)
        if choices is not None and value not in choices:
            return Problem(loc, f"must be one of {list(choices)}", "literal_error")
        return None
    domain = domain_of(algorithm, name)
    if domain is not None and value not in domain:
        return Problem(loc, f"must be in {domain}", "out_of_range")
    return None


def domain_of(algorithm: str, name: str) -> Interval | None:
    """The domain of numeric parameter ``name`` of ``algorithm``; None for a string or a name
    without one."""
    kind = POLICIES[algorithm]
    for family, domains in FAMILY_DOMAINS.items():
        if issubclass(kind, family) and name in domains:
            return domains[name]
    return PARAM_DOMAINS.get(name)


def effective_params(algorithm: str, params: dict[str, Any]) -> dict[str, Any]:
    """``params`` completed with the constructor's defaults."""
    init = inspect.signature(POLICIES[algorithm].__init__).parameters
    defaults = {
        name: p.default for name, p in init.items() if p.default is not inspect.Parameter.empty
    }
    return {**defaults, **params}


def _bootstrap_members(full: dict[str, Any]) -> int:
    """PLOT's bootstrap members (each a base-like fit and a network), 0 without the coin."""
    return int(full["bootstrap_members"]) if full.get("coin") == "bootstrap" else 0


def adam_steps(algorithm: str, params: dict[str, Any]) -> int:
    """Adam steps per decide at most: the base model's (times PLOT's ``l2_candidates``, each
    candidate a full base fit, plus one more fit for PLOT's screen and one per bootstrap member
    with ``coin="bootstrap"``), plus PLOT's clone's (None: 8x steps, as
    :meth:`PLOT._optimistic_clone` reads it).

    Examples
    --------
    >>> no_screen = {"screen_weight_decay": None}
    >>> adam_steps("plot", no_screen), adam_steps("plot", {**no_screen, "l2_candidates": 3})
    (200, 400)
    >>> adam_steps("plot", {"screen_weight_decay": 1e-4})  # one more base fit for the screen
    300
    >>> adam_steps("plot", {"coin": "bootstrap", "bootstrap_members": 4})  # and four members
    700
    """
    full = effective_params(algorithm, params)
    steps = int(full["steps"])
    if "clone_steps" not in full:
        return steps
    clone = full["clone_steps"]
    fits = int(full.get("l2_candidates", 1)) + (full.get("screen_weight_decay") is not None)
    base = steps * (fits + _bootstrap_members(full))
    return base + (8 * steps if clone is None else int(clone))


def training_work(algorithm: str, params: dict[str, Any], n_features: int) -> float:
    """The estimated training work of one decide, in the units of ``max_training_work``:
    ``adam_steps x (n_features x hidden x (batch_size + ADAM_ROWS) + STEP_WORK)``.

    Examples
    --------
    >>> f"{training_work('plot_paper', {'clone_steps': 100}, 8):.3g}"  # 200 steps, 8 x 40
    '2.04e+08'
    """
    full = effective_params(algorithm, params)
    per_step = n_features * full["hidden"] * (full["batch_size"] + ADAM_ROWS) + STEP_WORK
    return float(adam_steps(algorithm, params) * per_step)


def checkpoint_numbers(algorithm: str, params: dict[str, Any], n_features: int) -> int:
    """How many numbers a checkpoint of the policy holds: the network's weights, plus
    NeuralUCB's diagonal design (one per weight) or Neural-LinUCB's (hidden + 1)^2 design, or
    for PLOT its band's diagonal design (``nu`` set), its screen's weights
    (``screen_weight_decay`` set), with ``l2_candidates = K > 1`` the K candidates' weights
    and scores, with ``coin="bootstrap"`` the members' weights, and with
    ``margin_count="leverage"`` its (hidden + 1)^2 design.

    Examples
    --------
    >>> checkpoint_numbers("greedy", {"hidden": 40}, 3)  # 3*40 + 40 + 40 + 1
    201
    >>> checkpoint_numbers("neural_linucb", {"hidden": 40}, 3)
    1882
    >>> no_screen = {"hidden": 40, "screen_weight_decay": None}
    >>> checkpoint_numbers("plot", {**no_screen, "l2_candidates": 3}, 3)  # 201 + 3 x 202
    807
    >>> checkpoint_numbers("plot", {"hidden": 40, "screen_weight_decay": 1e-4}, 3)  # 2 x 201
    402
    >>> checkpoint_numbers("plot", {"hidden": 40, "coin": "bootstrap"}, 3)  # and 4 members
    1206
    >>> checkpoint_numbers("plot", {"hidden": 40, "margin_count": "leverage"}, 3)  # 402 + 41^2
    2083
    """
    full = effective_params(algorithm, params)
    hidden = int(full["hidden"])
    theta = n_features * hidden + 2 * hidden + 1
    kind = POLICIES[algorithm]
    if issubclass(kind, PLOT):
        band = theta if full.get("nu") is not None else 0
        screen = theta if full.get("screen_weight_decay") is not None else 0
        k = int(full.get("l2_candidates", 1))
        members = _bootstrap_members(full) * theta
        leverage = (hidden + 1) ** 2 if full.get("margin_count") == "leverage" else 0
        return theta + band + screen + (k * (theta + 1) if k > 1 else 0) + members + leverage
    if issubclass(kind, NeuralUCB):
        return 2 * theta
    if issubclass(kind, NeuralLinUCB):
        return theta + (hidden + 1) ** 2
    return theta


# The parameters each estimate grows with: a refusal names those that count for the spec
# (_lowerable), so a client knows what to lower.
_WORK_PARAMS = (
    "steps",
    "clone_steps",
    "hidden",
    "batch_size",
    "l2_candidates",
    "bootstrap_members",
)
_CHECKPOINT_PARAMS = ("hidden", "l2_candidates", "bootstrap_members")


def _lowerable(algorithm: str, params: dict[str, Any], names: tuple[str, ...]) -> list[str]:
    """Those of ``names`` the policy takes whose lowering would lower this spec's estimate:
    PLOT's members count only with its bootstrap coin, its L2 candidates only from two on.

    Examples
    --------
    >>> _lowerable("plot", {}, _CHECKPOINT_PARAMS)
    ['hidden']
    >>> _lowerable("plot", {"coin": "bootstrap", "l2_candidates": 2}, _CHECKPOINT_PARAMS)
    ['hidden', 'l2_candidates', 'bootstrap_members']
    """
    full = effective_params(algorithm, params)
    inert = set()
    if _bootstrap_members(full) == 0:
        inert.add("bootstrap_members")
    if int(full.get("l2_candidates", 1)) <= 1:
        inert.add("l2_candidates")
    allowed = hyper_parameter_names(algorithm)
    return [name for name in names if name in allowed and name not in inert]


def _check_cost(
    algorithm: str, params: dict[str, Any], n_features: int, limits: CostLimits | None
) -> None:
    limits = limits or CostLimits.from_settings(Settings())
    problems = []
    work = training_work(algorithm, params, n_features)
    if work > limits.max_training_work:
        msg = (
            f"estimated training work per decide {work:.3g} (Adam steps x (features x hidden x "
            f"(batch_size + {ADAM_ROWS}) + {STEP_WORK:g}), with {n_features} features) exceeds "
            f"the server's max_training_work {limits.max_training_work:.3g}"
        )
        problems += [
            Problem((*PARAMS_LOC, name), msg, "too_costly")
            for name in _lowerable(algorithm, params, _WORK_PARAMS)
        ]
    numbers = checkpoint_numbers(algorithm, params, n_features)
    if numbers > limits.max_checkpoint_params:
        msg = (
            f"a checkpoint of {numbers} numbers (with {n_features} features) exceeds the "
            f"server's max_checkpoint_params {limits.max_checkpoint_params}"
        )
        problems += [
            Problem((*PARAMS_LOC, name), msg, "too_costly")
            for name in _lowerable(algorithm, params, _CHECKPOINT_PARAMS)
        ]
    if problems:
        raise InvalidInput(problems)


def _finite(kind: Any) -> Any:
    if kind is float:
        return FiniteNumber
    args = typing.get_args(kind)
    if args and float in args:  # float | None
        return FiniteNumber | None
    return kind
