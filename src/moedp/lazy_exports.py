"""Package namespaces whose names load their module on first use (PEP 562), so that importing a
package's light parts (configs, names) does not pull in torch and the rest."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(package: str, module_of: dict[str, str], namespace: dict) -> tuple[Callable, Callable]:
    """(__getattr__, __dir__) for `package`: name -> its submodule's attribute (`module_of` maps each
    exported name to the submodule defining it); `namespace` is the package's globals()."""

    def __getattr__(name: str):
        if name not in module_of:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{module_of[name]}"), name)

    def __dir__() -> list[str]:
        return sorted([*namespace, *module_of])

    return __getattr__, __dir__
