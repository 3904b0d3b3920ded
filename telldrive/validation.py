"""A pydantic ValidationError as the one line a user reads: where, then what."""

from __future__ import annotations

from pydantic import ValidationError


def first_error(exc: ValidationError) -> tuple[str, str]:
    """(where, what) of the first complaint: the dotted location ('' for the whole model) and
    pydantic's message without its "Value error, " prefix."""
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"])
    return where, str(err["msg"]).removeprefix("Value error, ")


def one_line(exc: ValidationError) -> str:
    """``where: what`` of the first complaint (``what`` alone for the whole model)."""
    where, what = first_error(exc)
    return f"{where}: {what}" if where else what
