"""The text of a model: a model file read with its checks, or a built-in model's file.

Kept apart from :mod:`.files` (which builds the system, with SymPy) so that the text of a model can
be read, and hashed, without importing SymPy: a warm return map (:mod:`hybavg._described`) starts
from it.
"""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

from ..errors import ModelFileError, UnknownModelError

__all__ = ["MAX_FILE_BYTES", "builtin_models", "builtin_text", "model_text", "read_file_text"]

MAX_FILE_BYTES = 1_000_000


def _file_kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_file_text(path: str | Path) -> str:
    """The text of a model file (a regular file of at most ``MAX_FILE_BYTES`` bytes of UTF-8; no
    more is read)."""
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {str(p)!r}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ModelFileError(f"model file {str(p)!r} is {_file_kind(st.st_mode)}; expected a .toml file")
    if st.st_size > MAX_FILE_BYTES:
        raise ModelFileError(f"{p}: file of {st.st_size} bytes is larger than {MAX_FILE_BYTES} bytes")
    try:
        # O_NONBLOCK: should the path be replaced by a FIFO after the check, opening it does not hang
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise ModelFileError(f"model file {str(p)!r} is not a regular file; expected a .toml file")
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ModelFileError(f"cannot read model file {str(p)!r}: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:  # the file grew after the size check
        raise ModelFileError(f"{p}: file larger than {MAX_FILE_BYTES} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


#: the built-in model files (shipped inside the package, beside this module)
_BUILTINS = Path(__file__).resolve().parent / "builtins"


def builtin_models() -> dict[str, str]:
    """Names of the built-in models mapped to their one-line descriptions."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib

    out = {}
    for entry in sorted(_BUILTINS.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".toml"):
            text = entry.read_text(encoding="utf-8")
            try:
                desc = tomllib.loads(text).get("description", "")
            except tomllib.TOMLDecodeError:  # pragma: no cover - shipped files are tested
                desc = ""
            out[entry.name[:-5]] = str(desc)
    return out


def _builtin_names() -> set[str]:
    """Names of the built-in models (the files alone: none is parsed)."""
    return {e.name[:-5] for e in _BUILTINS.iterdir() if e.name.endswith(".toml")}


def builtin_text(name: str) -> str:
    """Text of a built-in model file."""
    entry = _BUILTINS / f"{name}.toml"
    if not name or "/" in name or "\\" in name or name.startswith(".") or not entry.is_file():
        raise UnknownModelError(f"no built-in model {name!r} (built-ins: {', '.join(builtin_models())})")
    return entry.read_text(encoding="utf-8")


def model_text(name_or_path: str | Path) -> tuple[str, str]:
    """(text, source) of a built-in model by name or of a model file by path; ``source`` names it in
    messages (``<built-in NAME>`` or the path).

    Parameters
    ----------
    name_or_path : str or Path
        A built-in name (``hybavg models`` lists them), or a path to a ``.toml`` file.

    Raises
    ------
    UnknownModelError
        When the name is neither a built-in nor an existing file.
    ModelFileError
        When the file cannot be read (not a regular file, too large, not UTF-8).
    """
    text_name = str(name_or_path)
    path = Path(text_name)
    if text_name in _builtin_names():
        return builtin_text(text_name), f"<built-in {text_name}>"
    if path.exists():  # a file, or a directory, FIFO or device: read_file_text says what it is
        return read_file_text(path), str(path)
    if path.suffix == ".toml" or "/" in text_name or "\\" in text_name:
        raise UnknownModelError(f"model file {text_name!r} does not exist")
    raise UnknownModelError(f"{text_name!r} is neither a built-in model nor a file "
                            f"(built-ins: {', '.join(builtin_models())})")
