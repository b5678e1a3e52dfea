"""Domain errors: raised by the encoder, the engine and the store, turned into HTTP by the API.

Each carries a list of problems in FastAPI's validation shape, ``{"loc", "msg", "type"}``, so that
every error response names the offending field or item the same way.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

Loc = tuple[str | int, ...]


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a request: where (``loc``), what (``msg``), and a machine tag."""

    loc: Loc
    msg: str
    type: str

    def as_dict(self) -> dict[str, object]:
        return {"loc": list(self.loc), "msg": self.msg, "type": self.type}


class ServiceError(Exception):
    """Base of the domain errors; ``status_code`` is the HTTP status the API answers with."""

    status_code = 400

    def __init__(self, problems: Sequence[Problem] | Problem):
        self.problems: list[Problem] = (
            [problems] if isinstance(problems, Problem) else list(problems)
        )
        super().__init__("; ".join(f"{list(p.loc)}: {p.msg}" for p in self.problems))


class InvalidInput(ServiceError):
    """The request is well-formed JSON but its content is not acceptable (422)."""

    status_code = 422


class NotFound(ServiceError):
    """A policy or decision that does not exist (404)."""

    status_code = 404


class Conflict(ServiceError):
    """The request contradicts what is stored (409): a name taken, an outcome already set..."""

    status_code = 409


class Unauthorized(ServiceError):
    """Missing or wrong API key (401)."""

    status_code = 401


class Unavailable(ServiceError):
    """The database cannot be reached or a policy cannot be loaded (503)."""

    status_code = 503
