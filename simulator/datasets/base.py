"""The ``Dataset`` container, the shared table encoding, and data-folder lookup."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

DATA_DIR_ENV = "PLOT_DATA_DIR"
DEFAULT_DATA_DIR = Path("data")
# The shared indicator of the categories a capped column does not keep (see encode_table);
# bracketed so that it does not merge with a real category named "other".
OTHER_CATEGORY = "(other)"


@dataclass(frozen=True, eq=False)
class Dataset:
    """A binary-labelled data set ready for the replay simulator.

    ``eq=False`` keeps identity equality and hashing: field-wise ``==`` on arrays is ambiguous.

    Attributes
    ----------
    name
        The spec it was loaded from (``"adult"``, ``"csv:/path/file.csv"``, ...).
    X
        Features, float32, shape ``(n, d)``, C-contiguous.
    y
        Labels, int64, shape ``(n,)``, values in {0, 1}; 1 = repays / positive class.
    feature_names
        One name per column of ``X``.
    mu
        float64 ``(n,)``, the true ``P(y = 1 | x)`` where known (generated sets), else None.
    raw
        The applicants' columns before encoding, one row per row of ``X`` (same order, index
        ``0..n-1``): numeric columns float64, categorical ones str (see :func:`raw_table`).
        What a lender's systems would send by name (the replay's rules and monitored fields);
        None where the set has none (the generated sets, MNIST, csv).
    """

    name: str
    X: np.ndarray
    y: np.ndarray
    feature_names: list[str]
    mu: np.ndarray | None = None
    raw: pd.DataFrame | None = None

    def __post_init__(self) -> None:
        # Fail at construction rather than deep inside a replay.
        if self.X.dtype != np.float32 or self.X.ndim != 2 or not self.X.flags.c_contiguous:
            raise ValueError(
                f"{self.name}: X must be a C-contiguous 2-D float32 array, "
                f"got {self.X.dtype} with shape {self.X.shape}"
            )
        n, d = self.X.shape
        if not np.isfinite(self.X).all():
            raise ValueError(f"{self.name}: X must be finite (no NaN or infinity)")
        if self.y.dtype != np.int64 or self.y.shape != (n,):
            raise ValueError(
                f"{self.name}: y must be int64 of shape ({n},), "
                f"got {self.y.dtype} with shape {self.y.shape}"
            )
        if n and not np.isin(self.y, (0, 1)).all():
            raise ValueError(f"{self.name}: y must only hold 0 and 1")
        if len(self.feature_names) != d:
            raise ValueError(
                f"{self.name}: {len(self.feature_names)} feature names for {d} feature columns"
            )
        if self.mu is not None and (self.mu.dtype != np.float64 or self.mu.shape != (n,)):
            raise ValueError(
                f"{self.name}: mu must be float64 of shape ({n},), "
                f"got {self.mu.dtype} with shape {self.mu.shape}"
            )
        if self.raw is not None and (
            len(self.raw) != n or not self.raw.index.equals(pd.RangeIndex(n))
        ):
            raise ValueError(
                f"{self.name}: raw must have one row per row of X, indexed 0..{n - 1}, "
                f"got {len(self.raw)} rows"
            )

    @property
    def n_features(self) -> int:
        """Number of feature columns ``d``."""
        return int(self.X.shape[1])


def data_dir() -> Path:
    """Return the folder holding the ``adult/``, ``bank/`` and ``mnist/`` sub-folders.

    Returns
    -------
    folder
        ``$PLOT_DATA_DIR`` if that variable is set and non-empty, else ``Path("data")``
        (relative to the current working directory). From the project root the shared
        copy is ``../shared/datasets``.
    """
    configured = os.environ.get(DATA_DIR_ENV, "").strip()
    return Path(configured) if configured else DEFAULT_DATA_DIR


def resolve_data_dir(folder: Path | str | None) -> Path:
    """Return ``folder`` as a ``Path`` if given, else :func:`data_dir`."""
    return Path(folder) if folder is not None else data_dir()


def require_file(path: Path, dataset: str, source: str) -> Path:
    """Return ``path`` if it is a file, else raise a ``FileNotFoundError`` that says what to do.

    Parameters
    ----------
    path
        The exact file looked for.
    dataset
        Human name of the data set, e.g. ``"UCI Adult"``.
    source
        Where to download it.

    Raises
    ------
    FileNotFoundError
        Naming the path, the data set, its source, and ``PLOT_DATA_DIR``.
    """
    if not path.is_file():
        raise FileNotFoundError(
            f"{dataset} file not found: {path}. Download it from {source} and place it there, "
            f"or set {DATA_DIR_ENV} to the folder holding adult/, bank/ and mnist/ "
            f"(unset, it defaults to '{DEFAULT_DATA_DIR}' in the working directory)."
        )
    return path


def encode_table(
    frame: pd.DataFrame,
    numeric_columns: Sequence[str],
    categorical_columns: Sequence[str],
    *,
    missing_category: str = "missing",
    max_categories: int | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Encode a table as standardised numerics followed by one-hot categoricals.

    Numeric columns are standardised with the whole table's mean and (population) standard
    deviation; a constant column's std is taken as 1, and missing values (and infinities)
    become the mean (0 after standardising). Categorical values are stripped strings, missing
    values become ``missing_category``; each column expands to one indicator per category, in
    sorted order.

    Parameters
    ----------
    frame
        The table, features only (no label column).
    numeric_columns, categorical_columns
        Which columns to encode and how, in output order.
    missing_category
        Category given to missing categorical values.
    max_categories
        If given, each categorical column keeps at most this many of its categories: the most
        frequent ones seen in at least two rows (ties in sorted order), and ``missing_category``
        besides. The others share one indicator, :data:`OTHER_CATEGORY`, so that an identifier
        or a free-text column cannot turn into one column per row.

    Returns
    -------
    X
        float32, C-contiguous, shape ``(n, n_numeric + total categories)``.
    feature_names
        ``col`` for numerics, ``col=value`` for indicators.

    Examples
    --------
    >>> frame = pd.DataFrame({"job": ["a", "b", "a", "c", "c", "a"]})
    >>> X, names = encode_table(frame, [], ["job"], max_categories=1)
    >>> names, X[:, 0].tolist()
    (['job=(other)', 'job=a'], [0.0, 1.0, 0.0, 1.0, 1.0, 0.0])
    """
    n = len(frame)
    blocks: list[np.ndarray] = []
    names: list[str] = []

    for column in numeric_columns:
        values = pd.to_numeric(frame[column]).to_numpy(dtype=np.float64, na_value=np.nan)
        present = np.isfinite(values)
        mean = float(values[present].mean()) if present.any() else 0.0
        values = np.where(present, values, mean)
        std = float(values.std())
        standardised = (values - mean) / (std if std > 0 else 1.0)
        blocks.append(standardised.astype(np.float32)[:, None])
        names.append(column)

    for column in categorical_columns:
        series = frame[column]
        text = series.where(series.notna(), missing_category).astype(str).str.strip()
        if max_categories is not None:
            kept = [missing_category, *frequent_categories(text, max_categories)]
            text = text.where(text.isin(kept), OTHER_CATEGORY)
        codes, categories = pd.factorize(text, sort=True)
        one_hot = np.zeros((n, len(categories)), dtype=np.float32)
        one_hot[np.arange(n), codes] = 1.0
        blocks.append(one_hot)
        names.extend(f"{column}={category}" for category in categories)

    if not blocks:
        return np.zeros((n, 0), dtype=np.float32), names
    X = np.ascontiguousarray(np.hstack(blocks))
    return X, names


def frequent_categories(text: pd.Series, limit: int) -> list[str]:
    """The at most ``limit`` most frequent values of ``text`` seen in two rows or more.

    Ties are taken in sorted order, so the choice does not depend on the row order.

    Examples
    --------
    >>> frequent_categories(pd.Series(["b", "a", "b", "a", "c"]), 5)
    ['a', 'b']
    """
    counts = text.value_counts()
    repeated = sorted((-int(count), str(value)) for value, count in counts.items() if count >= 2)
    return [value for _, value in repeated[:limit]]


def raw_table(
    frame: pd.DataFrame,
    numeric_columns: Sequence[str],
    categorical_columns: Sequence[str],
    *,
    missing_category: str = "missing",
) -> pd.DataFrame:
    """The columns :func:`encode_table` encodes, as values an applicant would carry.

    Numeric columns as float64 (missing values stay NaN); categorical columns as the stripped
    strings :func:`encode_table` one-hot encodes (missing values become ``missing_category``).
    Columns in the frame's order, index ``0..n-1``.

    Examples
    --------
    >>> frame = pd.DataFrame({"job": [" a", "b"], "age": [30, 41], "y": [1, 0]})
    >>> raw = raw_table(frame, ["age"], ["job"])
    >>> list(raw.columns), raw["age"].tolist(), raw["job"].tolist()
    (['job', 'age'], [30.0, 41.0], ['a', 'b'])
    """
    wanted = set(numeric_columns) | set(categorical_columns)
    columns: dict[str, pd.Series] = {}
    for column in [c for c in frame.columns if c in wanted]:
        series = frame[column].reset_index(drop=True)
        if column in numeric_columns:
            columns[column] = pd.to_numeric(series).astype(np.float64)
        else:
            text = series.where(series.notna(), missing_category).astype(str).str.strip()
            columns[column] = text.astype(object)
    return pd.DataFrame(columns, index=pd.RangeIndex(len(frame)))
