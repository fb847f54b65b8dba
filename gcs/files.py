"""Files at the edge: reading a user's text file with an error that names it (mission, plan,
key files), and writing an output file whole or not at all (:func:`atomic_output`)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from planners.errors import ValidationError

__all__ = ["atomic_output", "read_text"]


def read_text(
    path: str | os.PathLike[str], what: str, error: type[ValidationError] = ValidationError
) -> str:
    """The UTF-8 text of ``path``; ``error("<path>: <what> not found")`` or
    ``error("<path>: cannot read <what> (<reason>)")`` when it cannot be had."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: cannot read {what} ({exc})") from None


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Write ``path`` whole or not at all: the body writes the yielded ``<path>.part`` (its
    folder made first), which replaces ``path`` when the body returns and is removed when it
    raises, so a reader never sees a half-written file and a failed write leaves the old one."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".part")
    try:
        yield tmp
        os.replace(tmp, p)
    finally:
        tmp.unlink(missing_ok=True)
