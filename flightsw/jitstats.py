"""How the numba kernels loaded so far came to be: compiled in this process, or loaded from the
on-disk cache (``NUMBA_CACHE_DIR``, or ``__pycache__`` next to the sources).

The service reports :func:`summary` in its ``started`` event (after the warm-up, before the
loop) and its ``stopped`` event; ``tools/install-target`` compiles the cache at install time
and then checks, in a fresh process, that a warm-up compiles nothing. Counted from numba's
own per-dispatcher counters (``Dispatcher._cache_hits`` / ``_cache_misses``: a miss is a
compilation) over every dispatcher reachable as a module attribute (all kernels of this
project are module-level ``@kernel`` functions, see flightsw/kernels.py). Called outside the cycle only.
"""
from __future__ import annotations

import sys


def summary() -> dict:
    """{"compiled": N, "cache_hits": M, "compiled_functions": [...], "cache_dir": str}."""
    try:
        from numba import config
        from numba.core.dispatcher import Dispatcher
    except ImportError:                      # numba absent: nothing to report
        return {"compiled": 0, "cache_hits": 0, "compiled_functions": [], "cache_dir": None}
    seen: set[int] = set()
    compiled, hits, names = 0, 0, []
    for mod in list(sys.modules.values()):
        attrs = getattr(mod, "__dict__", None)
        if not isinstance(attrs, dict):
            continue
        for obj in list(attrs.values()):
            if not isinstance(obj, Dispatcher) or id(obj) in seen:
                continue
            seen.add(id(obj))
            misses = sum(obj._cache_misses.values())
            hits += sum(obj._cache_hits.values())
            if misses:
                compiled += misses
                names.append(f"{obj.py_func.__module__}.{obj.py_func.__qualname__}")
    return {"compiled": compiled, "cache_hits": hits, "compiled_functions": sorted(names),
            "cache_dir": config.CACHE_DIR or None}
