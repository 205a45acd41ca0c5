"""Reading a text file the user named: size-limited, UTF-8, one-line errors."""

from __future__ import annotations

from pathlib import Path

from ..errors import WorldError

MAX_FILE_BYTES = 20 * 1024 * 1024


def read_text_file(path: Path, label: str) -> str:
    """The file's text; WorldError starting with ``label`` when it is missing, not a regular
    file, too large or not UTF-8."""
    path = Path(path)
    if not path.exists():
        raise WorldError(f"{label}: no such file")
    if not path.is_file():
        raise WorldError(f"{label}: not a regular file")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise WorldError(f"{label}: file is {size} bytes, larger than the {MAX_FILE_BYTES} allowed")
    try:
        return path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError) as e:
        raise WorldError(f"{label}: cannot read as UTF-8 text ({type(e).__name__})") from None
