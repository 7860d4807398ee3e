"""Package exports resolved on first use (PEP 562), so that importing a package, or one light
module of it, does not import every module the package exports from."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence


def lazy_exports(package: str, exports: Mapping[str, Sequence[str]]) -> Callable[[str], object]:
    """A module-level ``__getattr__`` for ``package`` that imports ``exports[module]`` names from
    their module when first asked for.

    Args:
        package: The package's ``__name__`` (for the error message).
        exports: Module name to the names it provides.
    """
    module_of = {name: module for module, names in exports.items() for name in names}

    def module_getattr(name: str) -> object:
        if name not in module_of:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(module_of[name]), name)

    return module_getattr
