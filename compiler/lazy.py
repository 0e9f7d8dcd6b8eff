"""Heavy dependencies imported on first use, so a command that never needs one never pays for it.

`bpc check` on a program whose events carry no real or integer payloads needs no SMT solver, yet
importing z3 costs about 0.1 s (it loads libz3); a module that names z3 everywhere binds it with

    if TYPE_CHECKING:
        import z3                      # the type checker sees the real module
    else:
        z3 = lazy_module("z3")         # the first `z3.Something` imports it

and a table built from a dependency's constants is a :class:`LazyTable`.  Nothing else changes:
``z3.Real`` is the real function, ``isinstance(t, z3.ArithRef)`` the real class.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class LazyModule:
    """Stands for a module until an attribute is read: then imports it and keeps each attribute read
    (later reads are one dictionary look-up, as on the module itself)."""

    def __init__(self, name: str) -> None:
        self.__dict__["_lazy_name"] = name
        self.__dict__["_lazy_pending"] = {}

    def __getattr__(self, attr: str) -> Any:       # only called for attributes not read yet
        value = getattr(self._lazy_load(), attr)
        self.__dict__[attr] = value
        return value

    def _lazy_load(self) -> Any:
        module = importlib.import_module(self.__dict__["_lazy_name"])
        pending = self.__dict__["_lazy_pending"]
        while pending:                              # set-up asked for before the import, in order
            pending.pop(next(iter(pending)))(module)
        return module

    def __repr__(self) -> str:
        return f"<lazy module {self.__dict__['_lazy_name']!r}>"


_PROXIES: dict[str, LazyModule] = {}


def lazy_module(name: str) -> Any:
    """A stand-in for ``import name`` that imports it on first attribute access; one per name, shared
    by every module that asks (so a set-up pending on it runs whichever of them imports first)."""
    proxy = _PROXIES.get(name)
    if proxy is None:
        proxy = _PROXIES[name] = LazyModule(name)
    return proxy


def when_loaded(module: Any, key: str, setup: Callable[[Any], None]) -> None:
    """Run ``setup(module)`` now if ``module`` (a lazy one or a real one) is imported, else right after
    its import; a later call with the same ``key`` replaces a pending one (for a global setting such as
    z3's memory limit, where the last value set wins)."""
    if not isinstance(module, LazyModule):
        setup(module)
    elif module.__dict__["_lazy_name"] in sys.modules:
        setup(module._lazy_load())
    else:
        module.__dict__["_lazy_pending"][key] = setup


class LazyTable(Mapping[K, V], Generic[K, V]):
    """A read-only dict built by ``build`` on first look-up (for tables keyed by a lazy module's
    constants, which cannot be computed at import time without importing it)."""

    def __init__(self, build: Callable[[], dict[K, V]]) -> None:
        self._build: Callable[[], dict[K, V]] | None = build
        self._table: dict[K, V] = {}

    def _get(self) -> dict[K, V]:
        if self._build is not None:
            self._table, self._build = self._build(), None
        return self._table

    def __getitem__(self, key: K) -> V:
        return self._get()[key]

    def __contains__(self, key: object) -> bool:
        return key in self._get()

    def __iter__(self) -> Iterator[K]:
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def get(self, key: K, default: Any = None) -> Any:
        return self._get().get(key, default)
