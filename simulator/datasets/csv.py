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
# Text that means "no value" in a numeric column, besides what pandas already reads as missing
# ("", "NA", "NaN", "null", ...): UCI's "?" and a spreadsheet's dash.
CSV_MISSING_TOKENS = ("?", "-")
# A number as exports decorate it: a sign, a currency sign, a percent sign, accounting's
# parentheses for a negative, thousands grouped by "," (by "." with a decimal comma).
_PARENTHESES, _CURRENCY, _PERCENT = r"^\((.*)\)$", r"^([+-]?)\s*[$€£]\s*", r"\s*%$"
_GROUPED = {
    ",": r"^([+-]?\d{1,3}(?:,\d{3})+)(\.\d+)?$",
    ".": r"^([+-]?\d{1,3}(?:\.\d{3})+)(,\d+)?$",
}
# A date written year first (ISO 8601's order, "-" or "/"), with an optional time of day: read
# as days since 1970-01-01.
_YEAR_FIRST_DATE = r"^\d{4}([-/])\d{2}\1\d{2}(?:[T ]\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?)?$"
# Day or month first ("03/04/2021", "25.12.21"), a time of day optional: which comes first is
# the file's convention, read from the column only where a part above 12 tells it
# (day_or_month_first_days). Groups: first part, separator, second part, year, time.
_DAY_OR_MONTH_FIRST_DATE = (
    r"^(0?[1-9]|[12]\d|3[01])([/.-])(0?[1-9]|[12]\d|3[01])\2(\d{2}|\d{4})"
    r"(?:[T ](\d{2}:\d{2}(?::\d{2}(?:\.\d+)?)?))?$"
)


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
    not in ``drop``; columns of numbers (of a numeric dtype, or text whose every value is a
    number as exports decorate it: ``"13.5%"``, ``"$1,200"``, ``"?"`` for missing; see
    :func:`decorated_numbers`; or a date, as days: see :func:`year_first_days` and
    :func:`day_or_month_first_days`) are standardised (missing or infinite -> the column
    mean, i.e. 0), all others are categorical, one-hot in sorted category order (missing ->
    category ``"missing"``), each keeping ``missing`` and its 32 most frequent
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
    table, separator = read_table(path, label)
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
    for column in features:
        if not is_numeric_dtype(table[column]):
            numbers = decorated_numbers(table[column], separator)
            if numbers is None:
                numbers = year_first_days(table[column])
            if numbers is None:
                numbers = day_or_month_first_days(table[column])
            if numbers is not None:
                table[column] = numbers
            elif (example := _ambiguous_date(table[column])) is not None:
                warnings.warn(
                    f"{path}: column {column!r} looks like dates written day or month first "
                    f"({example!r}), but no part above 12 tells which, or they are not all "
                    "dates with a four-digit year and one separator, so it is read as text; "
                    "write them year first (2021-04-03) to have them read as dates",
                    stacklevel=2,
                )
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


def decorated_numbers(column: pd.Series, separator: str) -> pd.Series | None:
    """The column as numbers if every value is one as a spreadsheet exports it, else None.

    Stripped, a value is missing if pandas did not read one or it is ``"?"`` or ``"-"``. Else
    ``"(x)"`` is ``-x`` (accounting), a ``$``, ``€`` or ``£`` after an optional sign and a
    trailing ``%`` are dropped, and so are thousands separators: ``"1,234.5"``; or, in a file
    separated by ``;`` where some value of the column holds a comma, that comma is the decimal
    point and ``"1.234,5"`` is 1234.5 (the convention of spreadsheets in decimal-comma
    locales; without a comma in the column a ``.`` is the decimal point there too). Why: a
    column such as an interest rate written ``"13.56%"`` would otherwise be read as text and
    one-hot encoded, 32 categories kept of its hundreds, and the rate's order lost. Parsed
    once per distinct value.

    >>> decorated_numbers(pd.Series(["13.5%", " $1,234.5 ", "?", None, "(£2)"]), ",").tolist()
    [13.5, 1234.5, nan, nan, -2.0]
    >>> decorated_numbers(pd.Series(["1.234,5", "12,5", "-€3"]), ";").tolist()
    [1234.5, 12.5, -3.0]
    >>> decorated_numbers(pd.Series(["0.125", "0.15", "?"]), ";").tolist()  # no comma
    [0.125, 0.15, nan]
    >>> decorated_numbers(pd.Series(["36 months", "60 months"]), ",") is None
    True
    """
    codes, text = _distinct_values(column)
    text = text.str.replace(_PARENTHESES, r"-\1", regex=True)
    text = text.str.replace(_CURRENCY, r"\1", regex=True).str.replace(_PERCENT, "", regex=True)
    decimal_comma = separator == ";" and bool(text.str.contains(",", regex=False).any())
    thousands = "." if decimal_comma else ","
    parts = text.str.extract(_GROUPED[thousands])
    grouped = parts[0].str.replace(thousands, "", regex=False) + parts[1].fillna("")
    text = text.where(parts[0].isna(), grouped)
    if decimal_comma:
        text = text.str.replace(",", ".", regex=False)
    numbers = pd.to_numeric(text, errors="coerce").to_numpy(dtype=np.float64, na_value=np.nan)
    if not np.isfinite(numbers).any() or bool((np.isnan(numbers) & text.notna().to_numpy()).any()):
        return None
    return _per_row(numbers, codes, column.index)


def year_first_days(column: pd.Series) -> pd.Series | None:
    """The column as days since 1970-01-01 if every value is a date written year first, else
    None.

    A value is ``YYYY-MM-DD`` or ``YYYY/MM/DD``, optionally with a time of day (``T`` or a
    space, then ``HH:MM``, seconds optional), which counts as a fraction of a day; missing as
    in :func:`decorated_numbers`. A date that does not exist (``2021-02-30``) leaves the column
    text. Why: an application date read as text would be one-hot encoded, 32 of its many days
    kept, and its order lost; as days it is a number like any other (time of day included),
    which a replay in file order can also extrapolate. Day or month first (``03/04/2021``):
    :func:`day_or_month_first_days`.

    >>> year_first_days(pd.Series(["1970-01-02", "1970/01/01 12:00", "?", None])).tolist()
    [1.0, 0.5, nan, nan]
    >>> year_first_days(pd.Series(["9999-12-31", "0001-01-01T00:00:00.5"])).round(3).tolist()
    [2932896.0, -719162.0]
    >>> year_first_days(pd.Series(["?", "-"])) is None  # no date at all
    True
    >>> year_first_days(pd.Series(["2021-02-30"])) is None  # no such day
    True
    >>> year_first_days(pd.Series(["03/04/2021"])) is None
    True
    """
    codes, text = _distinct_values(column)
    given = text.notna().to_numpy()
    if not given.any() or not bool(text[given].str.fullmatch(_YEAR_FIRST_DATE).all()):
        return None
    days = _days_since_1970(text.str.replace("/", "-", regex=False))
    if bool(np.isnan(days[given]).any()):
        return None
    return _per_row(days, codes, column.index)


def day_or_month_first_days(column: pd.Series) -> pd.Series | None:
    """The column as days since 1970-01-01 if every value is a date written day or month
    first with a four-digit year, and some value tells which, else None.

    A value is ``D/M/YYYY`` or ``M/D/YYYY`` (``/``, ``.`` or ``-``, the same in every row; one
    or two digits each), optionally with a time of day as in :func:`year_first_days`; missing
    as in :func:`decorated_numbers`. The order is the column's: day first if some first part
    is above 12 and no second part is, month first the other way round. Where no part is
    above 12 (``03/04/2021`` alone), or both are in different rows, the order is not known and
    the column stays text, as it does with a two-digit year (its century is not known
    either), two separators (two sources, perhaps two conventions) or a date that does not
    exist; :func:`load_csv` then warns. Why: a European export writes day first, an American
    one month first, and reading either the wrong way round would scramble the dates
    silently; a column of a lender's applications almost always holds a day above 12, which
    tells.

    >>> day_or_month_first_days(pd.Series(["25.12.2021", "02.01.1970", "?"])).tolist()
    [18986.0, 1.0, nan]
    >>> day_or_month_first_days(pd.Series(["12-25-2021", "1-2-1970 12:00"])).tolist()
    [18986.0, 1.5]
    >>> day_or_month_first_days(pd.Series(["03/04/2021", "4/3/2021"])) is None  # either
    True
    >>> day_or_month_first_days(pd.Series(["25/12/2021", "03.04.2021"])) is None  # two ways
    True
    >>> day_or_month_first_days(pd.Series(["25/12/2021", "12/25/2021"])) is None  # both
    True
    >>> day_or_month_first_days(pd.Series(["25/12/21"])) is None  # which century?
    True
    >>> day_or_month_first_days(pd.Series(["31/02/2021", "13/01/2021"])) is None  # no such day
    True
    >>> day_or_month_first_days(pd.Series(["31.12.9999", "1.1.0001"])).tolist()  # no end
    [2932896.0, -719162.0]
    """
    codes, text = _distinct_values(column)
    given = text.notna().to_numpy()
    parts = text.str.extract(_DAY_OR_MONTH_FIRST_DATE)
    if not given.any() or bool(parts[0][given].isna().any()) or parts[1][given].nunique() > 1:
        return None
    first, second = parts[0].str.zfill(2), parts[2].str.zfill(2)
    if (first > "12").any():
        day, month = first, second
    elif (second > "12").any():
        day, month = second, first
    else:  # no part tells the order
        return None
    # Parts above 12 on both sides make a month above 12, and a two-digit year is no ISO 8601
    # year: either is NaN here, so the column stays text.
    days = _days_since_1970(parts[3] + "-" + month + "-" + day + ("T" + parts[4]).fillna(""))
    if bool(np.isnan(days[given]).any()):
        return None
    return _per_row(days, codes, column.index)


def _days_since_1970(iso_dates: pd.Series) -> np.ndarray:
    """Days since 1970-01-01 of dates written as ISO 8601 (``YYYY-MM-DD``, a time of day
    optional), a fraction for the time; NaN where missing or no such date."""
    stamps = pd.to_datetime(iso_dates, format="ISO8601", errors="coerce")
    # in microseconds, which span years 1-9999 (a "9999-12-31" no-end date included), where
    # nanoseconds stop at 2262
    moments = stamps.to_numpy(dtype="datetime64[us]", na_value=np.datetime64("NaT"))
    return (moments - np.datetime64(0, "us")) / np.timedelta64(1, "D")


def _distinct_values(column: pd.Series) -> tuple[np.ndarray, pd.Series]:
    """Each row's code and the column's distinct values, stripped, ``"?"``, ``"-"`` and blank
    as missing: a parser reads each distinct value once."""
    codes, distinct = pd.factorize(column)  # missing values: code -1
    text = pd.Series(distinct, dtype="string").str.strip()
    return codes, text.mask(text.isin(CSV_MISSING_TOKENS) | (text == ""))


def _per_row(parsed: np.ndarray, codes: np.ndarray, index: pd.Index) -> pd.Series:
    """The distinct values' parsed numbers spread back over the rows (missing: NaN)."""
    values = np.full(len(codes), np.nan)
    values[codes >= 0] = parsed[codes[codes >= 0]]
    return pd.Series(values, index=index)


def _ambiguous_date(column: pd.Series) -> str | None:
    """A value of the column if every value is a date written day or month first, else None:
    what :func:`load_csv` warns of."""
    _, text = _distinct_values(column)
    given = text.dropna()
    if not len(given) or not bool(given.str.fullmatch(_DAY_OR_MONTH_FIRST_DATE).all()):
        return None
    return str(given.iloc[0])


def read_table(path: Path, label: str) -> tuple[pd.DataFrame, str]:
    """Read ``path`` with its sniffed separator and the first encoding that decodes it.

    The label column is read as text, so that "1" stays "1" (not 1.0 in a column with missing
    values). Sniffing once and reading with pandas' C parser keeps a large book fast to load.

    Returns
    -------
    table, separator
        The file's rows and columns, and the separator they were split on.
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
            return pd.read_csv(
                path, sep=separator, encoding=encoding, dtype={label: str}
            ), separator
        except UnicodeDecodeError:  # also where the sample decoded and a later line does not
            continue
    raise AssertionError("unreachable: Latin-1 decodes every byte")
