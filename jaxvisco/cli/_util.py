"""Helpers of the command line shared by its commands: one error type, output targets probed
before any computing, atomic JSON."""

import json
import os
import tempfile
from pathlib import Path


class CLIError(Exception):
    pass


def _probe(folder: Path, flag: str, shown: Path) -> None:
    """Make ``folder`` (and its parents) and write a scratch file there, or refuse."""
    for parent in (folder, *folder.parents):
        if parent.exists():
            if not parent.is_dir():
                raise CLIError(f"{flag} {shown}: {parent} is a file, not a folder")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".jaxvisco-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise CLIError(f"{flag} {shown}: cannot write in {folder} ({e.strerror})") from None


def _check_target(path: Path, flag: str) -> None:
    """Refuse a file target that cannot be written, before any computing: a folder in its
    place, a parent that is a file, or no permission to write."""
    if path.is_dir():
        raise CLIError(f"{flag} {path}: is a folder, not a file")
    _probe(path.parent, flag, path)


def _write_json(path: Path, data) -> None:
    from ..thread._threadrun import _write_atomic

    text = json.dumps(data, indent=2, allow_nan=False)
    _write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def _assignments(text: str | None, what: str) -> dict:
    out = {}
    if not text:
        return out
    for item in text.split(","):
        if "=" not in item:
            raise CLIError(f"{what}: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise CLIError(f"{what}: {k.strip()} has a non-numeric value {v!r}") from None
    return out
