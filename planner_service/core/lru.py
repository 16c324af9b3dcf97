"""Bounded least-recently-used caches shared by the planner's threads.

The planner keeps what a replan can reuse in ``OrderedDict`` s keyed by exact bytes
(the groups' modes and cones, the analyses of scene geometries, the stamps of recent
goals, which geometries and hand groups were seen once). Server threads share them,
so every change is a single call on the dict (atomic under the GIL), and a key that
another thread dropped meanwhile is no error.
"""

from __future__ import annotations

import contextlib
from collections import OrderedDict
from typing import TypeVar

K = TypeVar("K")
V = TypeVar("V")

__all__ = ["remember", "touch"]


def remember(cache: OrderedDict[K, V], key: K, value: V, size: int) -> V:
    """Keep ``key -> value`` as the newest entry, dropping the oldest beyond ``size``;
    returns ``value``."""
    cache[key] = value
    while len(cache) > size:
        with contextlib.suppress(KeyError):  # another thread dropped it first
            cache.popitem(last=False)
    return value


def touch(cache: OrderedDict[K, V], key: K) -> None:
    """Mark ``key`` as the most recently used (nothing if another thread dropped it)."""
    with contextlib.suppress(KeyError):
        cache.move_to_end(key)
