"""``@record``: a frozen dataclass that is cheap to build, for the records built every tick.

A ``@dataclass(frozen=True)`` stores each field through ``object.__setattr__`` (its
``__setattr__`` refuses assignment), ~0.15 µs a field: 2.0 µs for a 12-field record
against 0.34 µs for a plain one (Python 3.11, this project's machines). The lockstep tick
builds about eighteen such records on the two sides (samples, estimate, law output,
allocation, decision…), so that was ~25 µs a tick of nothing but stores.

``record`` makes the frozen dataclass as usual (same fields, ``__eq__``, ``__repr__``,
``__hash__``, :class:`dataclasses.FrozenInstanceError` on assignment, ``dataclasses.replace``
and ``fields``) and replaces only its ``__init__`` by one that writes the fields straight
into the instance's ``__dict__``, then calls ``__post_init__`` if the class has one. Classes
whose fields it cannot pass that way (``init=False``, ``InitVar``, keyword-only, slots)
keep dataclass's own ``__init__``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["record"]


def record(cls: type[T]) -> type[T]:
    """``@dataclass(frozen=True)`` with a fast ``__init__`` (see the module docstring)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    annotations = cls.__dict__.get("__annotations__", {})
    if (any(not f.init or f.kw_only for f in fields) or "__slots__" in cls.__dict__
            or any("InitVar" in str(a) for a in annotations.values())):
        return cls
    namespace: dict[str, Any] = {"_MISSING": dataclasses.MISSING}
    params, stores = [], []
    for k, f in enumerate(fields):
        if f.default is not dataclasses.MISSING:
            namespace[f"_d{k}"] = f.default
            params.append(f"{f.name}=_d{k}")
            stores.append(f"_rec_dict[{f.name!r}] = {f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            namespace[f"_f{k}"] = f.default_factory
            params.append(f"{f.name}=_MISSING")
            stores.append(f"_rec_dict[{f.name!r}] = _f{k}() if {f.name} is _MISSING else {f.name}")
        else:
            params.append(f.name)
            stores.append(f"_rec_dict[{f.name!r}] = {f.name}")
    body = ["_rec_dict = self.__dict__", *stores]
    if hasattr(cls, "__post_init__"):
        body.append("self.__post_init__()")
    src = f"def __init__(self, {', '.join(params)}):\n    " + "\n    ".join(body) + "\n"
    exec(src, namespace)  # source built from the class's own field names only
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls
