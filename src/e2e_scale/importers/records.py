"""Text files of records (a trace CSV, a trajectory table) checked for the damage a reader would not see.

``pandas.read_csv`` and most dataset readers take a file cut off mid-line without a word: the last record
comes back with empty fields, or with its last number shortened (``13.40123`` cut to ``13.4``: a position
hundreds of metres off). A file is complete when it ends with a newline; where it does not, a last line
with fewer fields than the line before it was cut mid-record, and a last line with all its fields may
still have lost the end of its last one.
"""

from __future__ import annotations

import re
from pathlib import Path

from e2e_scale.errors import UserError
from e2e_scale.importers.base import UnitError

#: how much of a file's end is read to find its last two lines [bytes]
TAIL_BYTES = 1 << 16
_WHITESPACE = re.compile(rb"\s+")


def fields(line: bytes, sep: bytes | None) -> int:
    """The number of fields of a line (``sep`` None: separated by whitespace)."""
    if sep is None:
        return len(_WHITESPACE.split(line.strip())) if line.strip() else 0
    return line.count(sep) + 1


def last_record_complete(path: Path, what: str, sep: bytes | None = b",") -> bool:
    """True when ``path`` ends with a newline (or is empty); False when its last line has every field but
    no newline (its last field may be cut: the caller drops it); a UnitError (``truncated``) when the last
    line has fewer fields than the line before it. ``what`` starts the message (``import format=gnss``)."""
    size = path.stat().st_size
    if size == 0:
        return True
    with open(path, "rb") as fh:
        fh.seek(max(0, size - TAIL_BYTES))
        tail = fh.read()
    if tail.endswith((b"\n", b"\r")):
        return True
    lines = tail.splitlines()
    if len(lines) < 2:  # one line only (a header cut off, or a line longer than the tail): nothing to compare
        return len(lines) == 0
    got, want = fields(lines[-1], sep), fields(lines[-2], sep)
    if got < want:
        raise UnitError(
            f"{what}: {path} is cut off mid-record: its last line has {got} of {want} fields", "truncated"
        )
    return False


def complete_text_table(path: Path, what: str) -> None:
    """One line for a raw trajectory file (``.csv``, or whitespace-separated ``.txt``) that is empty, cut off
    mid-record or ends without a newline: a dataset's reader that takes the whole folder at once (trajdata's)
    takes each without a word, and one file stops the import."""
    if path.stat().st_size == 0:
        raise UserError(f"{what}: {path} is empty (0 bytes); restore it or remove it from the folder")
    try:
        complete = last_record_complete(path, what, b"," if path.suffix == ".csv" else None)
    except UserError as err:
        raise UserError(f"{err}; restore the file or remove it from the folder") from None
    if not complete:  # every field there, but the last may be cut short: the reader would take it as a value
        raise UserError(
            f"{what}: {path} ends without a newline, so its last record may be cut off; restore the file, "
            "or end it with a newline if it is complete"
        )
