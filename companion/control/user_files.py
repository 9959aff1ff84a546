"""Reading the files a user hands us (missions, configs, tuning and vehicle files) safely.

One rule for every loader: a file that is too large, not UTF-8, not the format it claims, or
nested deeper than a parser can follow raises ``InputFileError`` (a ``ValueError``) naming the
file; the caller turns it into its own error type (MissionError, ConfigError, ...). Nothing
else escapes, so a hostile file never becomes a traceback.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

MAX_FILE_BYTES = 10_000_000
"""Larger files are refused: no mission, config or vehicle file comes near 10 MB."""


class InputFileError(ValueError):
    """A user file that cannot be read as the format it claims; the message says why."""


def read_text(path: str | Path) -> str:
    """The file's text; InputFileError if missing, too large or not UTF-8."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InputFileError(f"{size} bytes: larger than {MAX_FILE_BYTES} bytes")
        data = p.read_bytes()
    except OSError as exc:
        raise InputFileError(f"cannot read ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"not UTF-8 text (byte {exc.start}: {exc.reason})") from None


def parse_toml(text: str) -> dict[str, Any]:
    """TOML text as a dict; InputFileError for invalid TOML or nesting too deep to parse."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"not valid TOML: {exc}") from None
    except RecursionError:
        raise InputFileError("not valid TOML: nested too deeply") from None


def parse_json(text: str) -> Any:
    """JSON text; InputFileError for invalid JSON, nesting too deep, or NaN/Infinity literals
    (not JSON, though Python's parser takes them)."""
    def refuse_constant(name: str) -> float:
        raise InputFileError(f"not valid JSON: {name} is not a JSON number")
    try:
        return json.loads(text, parse_constant=refuse_constant)
    except json.JSONDecodeError as exc:
        raise InputFileError(f"not valid JSON: {exc}") from None
    except RecursionError:
        raise InputFileError("not valid JSON: nested too deeply") from None
