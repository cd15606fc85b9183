"""Package names imported from their modules on first use (PEP 562), for cheap package imports."""

from __future__ import annotations

from importlib import import_module
from typing import Any, Callable


def lazy_exports(package: str, namespace: dict[str, Any], exports: dict[str, str]) -> Callable[[str], Any]:
    """The package's module-level ``__getattr__``: `name` from exports[name] (a module path), then
    cached in `namespace` (the package's globals()) so the next access is a plain lookup."""

    def __getattr__(name: str) -> Any:
        try:
            module = exports[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(import_module(module), name)
        namespace[name] = value
        return value

    return __getattr__
