"""A frozen dataclass made from its fields in one step, for hot paths.

A frozen dataclass's ``__init__`` sets each field through ``object.__setattr__``; a
control period makes a few dozen small ones (contact states, the scene of the moment,
task statuses, HFVCs). :func:`from_fields` makes the same instance as ``copy.copy``
does: the new object's ``__dict__`` set at once, about a third of the cost.
"""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["from_fields"]

_NEW, _SETATTR = object.__new__, object.__setattr__


def from_fields(cls: type[T], fields: dict[str, Any]) -> T:
    """``cls(**fields)`` for a dataclass without ``__post_init__`` (nothing to run) and
    ``fields`` holding every field, in field order; ``fields`` becomes its ``__dict__``.
    The tests of each caller compare the result with the constructor's."""
    obj = _NEW(cls)
    _SETATTR(obj, "__dict__", fields)
    return obj
