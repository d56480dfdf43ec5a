"""Lazy public names for a package's ``__init__``: the package is the public face of its
modules, and importing one module of it does not import the others."""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str], name: str) -> Any:
    """``name`` from the module of ``package`` that ``exports`` says it lives in."""
    module = exports.get(name)
    if module is None:
        raise AttributeError(f"module {package!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{package}.{module}"), name)
