"""The service's clock: aware UTC datetimes, the only kind the service stores or compares."""

from __future__ import annotations

from datetime import UTC, datetime


def utcnow() -> datetime:
    """The current time, aware, in UTC.

    Examples
    --------
    >>> utcnow().tzinfo is UTC
    True
    """
    return datetime.now(UTC)
