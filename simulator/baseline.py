"""The regret baseline: the policies' network trained on the whole data set, and its cache.

The fit takes 20,000 Adam steps, the same for every run of a data set, so
:func:`cached_baseline` keeps each fitted baseline on disk and a repeated grid skips the fit.
"""

from __future__ import annotations

import hashlib
import inspect
import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from service.policies.network import MLP
from service.policies.trainer import Trainer
from simulator.datasets import Dataset


@dataclass(frozen=True)
class Baseline:
    """What the full-data model decides on every row of a data set.

    Attributes
    ----------
    accept
        Row-wise ``p(x) >= 0.5``.
    accuracy
        Agreement of ``accept`` with the labels.
    """

    accept: np.ndarray
    accuracy: float
    source: str = field(default="fit", compare=False)
    """ "fit" (trained by this call) or "cache" (read from the cache), for logs and tests."""


def fit_baseline(
    dataset: Dataset, steps: int = 20_000, hidden: int = 40, lr: float = 0.01, seed: int = 0
) -> Baseline:
    """Train input -> ``hidden`` ReLU -> logit on all of ``dataset`` (20,000 Adam steps of
    minibatch 32, as the authors did) and decide every row with it."""
    rng = np.random.default_rng(seed)
    model = MLP(dataset.n_features, hidden, rng)
    X, y = torch.from_numpy(dataset.X), torch.from_numpy(dataset.y.astype(np.float32))
    Trainer(lr=lr).fit(model, X, y, np.arange(len(X)), steps, rng)
    accept = (model.logits(X) >= 0).numpy()
    return Baseline(accept=accept, accuracy=float((accept == (dataset.y == 1)).mean()))


log = logging.getLogger("simulator.baseline")

CACHE_ENV = "PLOT_CACHE_DIR"
# The files whose code decides the fitted baseline: any change to them is a new cache key.
_CODE = (
    Path(__file__),
    Path(inspect.getfile(MLP)),
    Path(inspect.getfile(Trainer)),
)


def default_cache_dir() -> Path:
    """``$PLOT_CACHE_DIR``, else ``~/.cache/plot-lending``."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "plot-lending")


def cache_key(dataset: Dataset, steps: int, hidden: int, lr: float, seed: int) -> str:
    """What a fitted baseline depends on, hashed: the data set's name and content (X and y),
    the fit's settings, the code of the fit (this module, the network, the trainer), the torch
    version and its thread count (which changes how float sums round)."""
    digest = hashlib.sha256()
    for part in (
        dataset.name,
        repr(dataset.X.shape),
        f"steps={steps} hidden={hidden} lr={lr!r} seed={seed}",
        f"torch={torch.__version__} threads={torch.get_num_threads()}",
    ):
        digest.update(part.encode() + b"\0")
    digest.update(np.ascontiguousarray(dataset.X).tobytes())
    digest.update(np.ascontiguousarray(dataset.y).tobytes())
    for path in _CODE:
        digest.update(path.read_bytes())
    return digest.hexdigest()


def cached_baseline(
    dataset: Dataset,
    steps: int = 20_000,
    cache_dir: str | Path | None = None,
    hidden: int = 40,
    lr: float = 0.01,
    seed: int = 0,
) -> Baseline:
    """:func:`fit_baseline`, fitted once per data set, settings and code, then read from disk.

    Parameters
    ----------
    dataset, steps, hidden, lr, seed
        As for :func:`fit_baseline`.
    cache_dir
        The cache folder; None or ``""``: :func:`default_cache_dir`; ``"off"``: no cache.

    Returns
    -------
    baseline
        Equal to ``fit_baseline(dataset, steps, hidden, lr, seed)`` in the same process
        settings (the key holds everything the fit depends on); ``source`` says which it was.
        An unreadable cache file is refitted and rewritten.
    """
    if str(cache_dir) == "off":
        return fit_baseline(dataset, steps, hidden, lr, seed)
    folder = Path(cache_dir) if cache_dir else default_cache_dir()
    path = folder / "baselines" / f"{cache_key(dataset, steps, hidden, lr, seed)}.npz"
    try:
        with np.load(path) as stored:
            accept = stored["accept"]
            if accept.shape == dataset.y.shape and accept.dtype == np.bool_:
                return Baseline(accept, float(stored["accuracy"]), source="cache")
    except FileNotFoundError:
        pass
    except Exception as error:  # a truncated or foreign file: refit and replace it
        log.warning("baseline cache %s unreadable (%s): refitting", path, error)
    baseline = fit_baseline(dataset, steps, hidden, lr, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    # write then rename: parallel grids never read a half-written file
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".npz", delete=False) as handle:
        np.savez(handle, accept=baseline.accept, accuracy=np.float64(baseline.accuracy))
    os.replace(handle.name, path)
    return baseline
