"""Reading the input files (scenarios, plans, missions): every failure is one line naming the file.

Each caller passes its own error type (ScenarioError, PlanFileError, MissionFileError) and the
words that name the file, so the message says which kind of input was bad.
"""

from __future__ import annotations

from pathlib import Path


def read_bytes(path: Path, error: type[Exception], label: str) -> bytes:
    """The bytes of `path`; a missing or unreadable file (a directory, no permission) raises `error`."""
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise error(f"{label}: not found") from None
    except OSError as exc:
        raise error(f"{label}: cannot read ({exc.strerror or exc})") from None


def decode_text(data: bytes, error: type[Exception], label: str) -> str:
    """`data` as UTF-8 text, or `error` saying it is not."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{label}: not UTF-8 text ({exc.reason})") from None


def read_text(path: Path, error: type[Exception], label: str) -> str:
    """The UTF-8 text of `path`, with the errors of read_bytes and decode_text."""
    return decode_text(read_bytes(path, error, label), error, label)
