"""Any CSV file with a binary label column."""

from __future__ import annotations

import csv
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from pandas.api.types import is_numeric_dtype

from .base import Dataset, encode_table

CSV_MISSING_CATEGORY = "missing"
# Categories kept per categorical column (encode_table's max_categories): a lender's file may
# hold identifiers or free text, which would otherwise become one indicator per row.
CSV_MAX_CATEGORIES = 32
CSV_SEPARATORS = ",;\t|"
# Tried in order: UTF-8 (with or without a byte-order mark), then Latin-1, which decodes any
# byte and is what older spreadsheet exports use.
CSV_ENCODINGS = ("utf-8-sig", "latin-1")
SNIFF_BYTES = 64 * 1024


def load_csv(
    path: Path | str,
    *,
    label: str,
    positive: str,
    drop: Sequence[str] = (),
) -> Dataset:
    """Load a CSV file with a header row: a lender's loan book, as exported.

    The separator (``,``, ``;``, tab or ``|``) is sniffed from the first 64 KiB; the text is
    read as UTF-8, else as Latin-1. Rows: the file's, less those with no ``label`` value (an
    outcome not known is not a default; a warning says how many). Positive class: rows whose
    ``label`` value, as text and stripped, equals ``positive``. Features: every other column
    not in ``drop``; columns of a numeric dtype are standardised (missing or infinite -> the
    column mean, i.e. 0), all others are categorical, one-hot in sorted category order
    (missing -> category ``"missing"``), each keeping ``missing`` and its 32 most frequent
    categories seen twice or more, with one ``(other)`` indicator for the rest. Numerics come
    first.

    Parameters
    ----------
    path
        The file, absolute or relative to the current working directory.
    label
        The label column.
    positive
        The label value of the positive class (compared as stripped text).
    drop
        Columns to leave out of the features.

    Returns
    -------
    dataset
        Named ``"csv:<path>"``.

    Raises
    ------
    FileNotFoundError
        If ``path`` is not a file.
    ValueError
        If ``label`` or a ``drop`` column is not in the file, no feature column remains, or
        ``positive`` matches no row or every row (the message lists the values seen).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"CSV file not found: {path} (resolved: {path.resolve()})")
    table = read_table(path, label)
    columns = [str(column) for column in table.columns]
    table.columns = columns

    if label not in columns:
        raise ValueError(f"label column {label!r} is not in {path}; columns: {columns}")
    unlabelled = int(table[label].isna().sum())
    if unlabelled:
        warnings.warn(
            f"{path}: {unlabelled} of {len(table)} rows have no {label!r} value and are left out",
            stacklevel=2,
        )
        table = table[table[label].notna()].reset_index(drop=True)
    unknown = [column for column in drop if column not in columns]
    if unknown:
        raise ValueError(f"drop column(s) {unknown} not in {path}; columns: {columns}")

    left_out = {label, *drop}
    features = [column for column in columns if column not in left_out]
    if not features:
        raise ValueError(f"{path}: no feature columns left after removing {sorted(left_out)}")
    numeric = [column for column in features if is_numeric_dtype(table[column])]
    categorical = [column for column in features if column not in numeric]

    label_text = table[label].astype(str).str.strip()
    y = (label_text == str(positive).strip()).to_numpy(dtype=np.int64)
    n_positive = int(y.sum())
    if not 0 < n_positive < len(y):
        seen = sorted(label_text.unique())
        shown = ", ".join(repr(value) for value in seen[:10]) + (", ..." if len(seen) > 10 else "")
        matches = "no row" if n_positive == 0 else "every row"
        raise ValueError(
            f"{path}: positive value {positive!r} matches {matches} of column {label!r}; "
            f"its values: {shown}"
        )
    X, feature_names = encode_table(
        table,
        numeric,
        categorical,
        missing_category=CSV_MISSING_CATEGORY,
        max_categories=CSV_MAX_CATEGORIES,
    )
    return Dataset(name=f"csv:{path}", X=X, y=y, feature_names=feature_names)


def read_table(path: Path, label: str) -> pd.DataFrame:
    """Read ``path`` with its sniffed separator and the first encoding that decodes it.

    The label column is read as text, so that "1" stays "1" (not 1.0 in a column with missing
    values). Sniffing once and reading with pandas' C parser keeps a large book fast to load.
    """
    for encoding in CSV_ENCODINGS:
        try:
            with path.open(encoding=encoding, newline="") as handle:
                sample = handle.read(SNIFF_BYTES)
            # Whole lines only: a line cut short would look like one with fewer fields.
            sample = sample[: sample.rfind("\n") + 1] or sample
            try:
                separator = csv.Sniffer().sniff(sample, delimiters=CSV_SEPARATORS).delimiter
            except csv.Error:  # one column, or a sample the sniffer cannot read: the comma
                separator = ","
            return pd.read_csv(path, sep=separator, encoding=encoding, dtype={label: str})
        except UnicodeDecodeError:  # also where the sample decoded and a later line does not
            continue
    raise AssertionError("unreachable: Latin-1 decodes every byte")
