"""The lazy namespaces of :mod:`kornia_fn` and :mod:`kornia_fn.io` (PEP 562): a name is imported from its module on
first use, so that what needs no torch (``kornia-fn --help``, reading an image) does not wait for it."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any, Callable


def lazy_namespace(package: str, names: Mapping[str, str],
                   namespace: dict[str, Any]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A package's ``__getattr__`` and ``__dir__``: each of ``names`` from its module (relative to ``package``),
    kept in ``namespace`` (the package's globals) once imported; any other attribute a submodule of that name, else
    an AttributeError."""

    def __getattr__(name: str) -> Any:
        if name in names:
            value = getattr(importlib.import_module(names[name], package), name)
            namespace[name] = value
            return value
        try:
            return importlib.import_module(f".{name}", package)
        except ModuleNotFoundError as error:
            if error.name != f"{package}.{name}":  # the submodule exists but needs what is missing
                raise
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return sorted({*namespace, *names})

    return __getattr__, __dir__
