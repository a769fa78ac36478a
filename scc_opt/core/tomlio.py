"""The one guarded reader of config files (experiments, planners, scenarios).

:func:`read_toml` reads a TOML file defensively: only regular files (never a
device such as ``/dev/zero``, a FIFO, a socket or a folder), at most
:data:`MAX_CONFIG_BYTES` (1 MiB), strictly UTF-8. Every failure is a
:class:`~scc_opt.core.errors.ConfigError` naming the file: not found, permission
denied, a NUL byte in the path, a name too long, not valid UTF-8 (with line
and column), malformed TOML.
"""

from __future__ import annotations

import errno
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .validation import as_path, short_repr

__all__ = ["read_toml", "MAX_CONFIG_BYTES"]

#: Largest config file read, in bytes (1 MiB).
MAX_CONFIG_BYTES = 1 << 20

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind(mode: int) -> str:
    for test, name in _KINDS:
        if test(mode):
            return name
    return "not a regular file"


def _open_error(exc: OSError) -> str:
    if isinstance(exc, FileNotFoundError):
        return "file not found"
    if isinstance(exc, PermissionError):
        return "permission denied (cannot read the file)"
    if isinstance(exc, IsADirectoryError):
        return "expected a TOML file, got a folder"
    if exc.errno == errno.ENAMETOOLONG:
        return "file name too long"
    if exc.errno == errno.ENOTDIR:
        return "a part of the path is not a folder"
    if exc.errno == errno.ELOOP:
        return "too many levels of symbolic links"
    return f"cannot open the file ({exc.strerror or exc})"


def _read_bytes(path: Path, src: str) -> bytes:
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:  # O_NONBLOCK: opening a FIFO must not wait for a writer
        fd = os.open(path, flags)
    except OSError as exc:
        raise ConfigError(_open_error(exc), source=src) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = _kind(st.st_mode)
            raise ConfigError(f"expected a regular TOML file, got {kind}", source=src)
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(
                f"file too large ({st.st_size} bytes; limit {MAX_CONFIG_BYTES} = 1 MiB)",
                source=src,
            )
        chunks, total = [], 0
        while total <= MAX_CONFIG_BYTES:  # the file may grow while we read it
            chunk = os.read(fd, MAX_CONFIG_BYTES + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > MAX_CONFIG_BYTES:
            raise ConfigError(f"file too large (limit {MAX_CONFIG_BYTES} = 1 MiB)", source=src)
        return b"".join(chunks)
    except OSError as exc:
        raise ConfigError(f"cannot read the file ({exc.strerror or exc})", source=src) from None
    finally:
        os.close(fd)


def _decode(data: bytes, src: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        start = exc.start
        line = data.count(b"\n", 0, start) + 1
        line_start = data.rfind(b"\n", 0, start) + 1
        col = len(data[line_start:start].decode("utf-8", errors="replace")) + 1
        raise ConfigError(
            f"not valid UTF-8 at line {line}, column {col} (byte 0x{data[start]:02x})",
            source=src,
        ) from None


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Read a TOML config file.

    Parameters
    ----------
    path : str or os.PathLike
        The file. It must be a regular file of at most :data:`MAX_CONFIG_BYTES`
        bytes, encoded in UTF-8.

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    ConfigError
        Naming the file: not found, permission denied, a folder, a device or a
        FIFO, too large, a NUL byte in the path or a name too long, invalid
        UTF-8 (line and column), malformed TOML.
    """
    p = as_path(None, path)
    src = str(p)
    text = _decode(_read_bytes(p, src), src)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML ({exc})", source=src) from None
    except RecursionError:
        raise ConfigError("malformed TOML (nested too deeply)", source=src) from None
    except (ValueError, OverflowError) as exc:  # e.g. an invalid date
        raise ConfigError(f"malformed TOML ({short_repr(str(exc), 200)})", source=src) from None
