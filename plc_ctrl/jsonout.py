"""Strict JSON for every ``--json``: never ``NaN`` or ``Infinity`` (they are not JSON).

``dumps(obj)`` serialises with ``allow_nan=False``. A number that is not finite becomes ``null``,
and a top-level mapping gains ``"null_reasons": {"key.path": "why"}`` saying why each is null —
the caller's reason where it gave one (``reasons={"runs[0].loosening_stiffness_n_per_mm": "…"}``,
or by key name alone: ``{"loosening_stiffness_n_per_mm": "…"}``), else "not a number" / "infinite".
numpy scalars and arrays are turned into plain numbers and lists.

    from plc_ctrl.jsonout import dumps
    print(dumps(result))
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np

REASONS_KEY = "null_reasons"


def finite(obj: Any, reasons: Mapping[str, str] | None = None) -> tuple[Any, dict[str, str]]:
    """``obj`` with every non-finite number replaced by None, and {key path: reason} for each."""
    nulls: dict[str, str] = {}
    return _clean(obj, "", reasons or {}, nulls), nulls


def dumps(obj: Any, reasons: Mapping[str, str] | None = None, **kwargs: Any) -> str:
    """``json.dumps`` that never writes NaN or Infinity (see the module doc); ``kwargs`` go to it."""
    clean, nulls = finite(obj, reasons)
    if nulls and isinstance(clean, dict):
        clean[REASONS_KEY] = {**clean.get(REASONS_KEY, {}), **nulls}
    return json.dumps(clean, allow_nan=False, **kwargs)


def _clean(v: Any, path: str, reasons: Mapping[str, str], nulls: dict[str, str]) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x, f"{path}.{k}" if path else str(k), reasons, nulls) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x, f"{path}[{i}]", reasons, nulls) for i, x in enumerate(v)]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist(), path, reasons, nulls)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isfinite(x):
            return x
        leaf = path.rsplit(".", 1)[-1]
        nulls[path] = reasons.get(path) or reasons.get(leaf) or ("not a number" if math.isnan(x) else
                                                                  f"{'+' if x > 0 else '-'}infinite")
        return None
    return v


def dumps_compact(obj: Any) -> str:
    """``dumps`` without spaces, at the speed of ``json.dumps`` when every number is finite (it
    only walks the data for the nulls and their reasons when one is not)."""
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return dumps(obj, separators=(",", ":"))
