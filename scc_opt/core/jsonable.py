"""numpy values as JSON values: the one conversion every written file and fingerprint uses.

:func:`to_jsonable` turns nested dicts, lists, tuples, numpy arrays and numpy scalars into
plain JSON types, in one of three forms:

``"exact"`` (default)
    Floats as they are, NaN and infinities included: Python's ``json`` writes them so they
    read back to the same float (saved runs).
``"strict"``
    Non-finite floats become ``null``: strict JSON for other readers (``summary.json``).
``"canonical"``
    A fingerprint form: floats as exact hex text, dict keys sorted, arrays tagged with
    their dtype and shape, frozen dataclasses as their fields (less ``source``, where a
    config was read from), anything else by ``repr`` (the experiment hash of ``--resume``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import numpy as np

__all__ = ["to_jsonable"]

Form = Literal["exact", "strict", "canonical"]


def to_jsonable(o: Any, form: Form = "exact") -> Any:
    """``o`` with every container and number as a plain JSON type (see the module doc).

    Parameters
    ----------
    o : object
        Nested dicts (keys become ``str``), lists, tuples, numpy arrays, numpy scalars.
    form : {"exact", "strict", "canonical"}

    Returns
    -------
    object
        Made of dict, list, str, int, float, bool and None only (``canonical``: no float).
    """
    if form == "canonical":
        return _canonical(o)
    if form not in ("exact", "strict"):
        raise ValueError(f"unknown form {form!r}; expected 'exact', 'strict' or 'canonical'")
    return _plain(o, form == "strict")


def _plain(o: Any, strict: bool) -> Any:
    if isinstance(o, dict):
        return {str(k): _plain(v, strict) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_plain(v, strict) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist(), strict) if strict else o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating | float):
        v = float(o)
        return None if strict and not math.isfinite(v) else v
    return o


def _canonical(o: Any) -> Any:
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {
            "__type__": type(o).__qualname__,
            **{
                f.name: _canonical(getattr(o, f.name))
                for f in dataclasses.fields(o)
                if f.name != "source"  # where a config was read from is not what it says
            },
        }
    if isinstance(o, dict):
        return {str(k): _canonical(v) for k, v in sorted(o.items(), key=lambda kv: str(kv[0]))}
    if isinstance(o, list | tuple):
        return [_canonical(v) for v in o]
    if isinstance(o, np.ndarray):
        return {"__array__": o.dtype.str, "shape": list(o.shape), "data": _canonical(o.tolist())}
    if isinstance(o, bool | np.bool_):
        return bool(o)
    if isinstance(o, int | np.integer):
        return int(o)
    if isinstance(o, float | np.floating):
        return float(o).hex()
    if o is None or isinstance(o, str):
        return o
    return repr(o)
