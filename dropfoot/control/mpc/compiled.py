"""The MPC's model functions as compiled C, through the compiled engine's machinery.

:func:`compiled_function` generates C for a casadi Function
(:func:`dropfoot.model.codegen.generate_source`), compiles it once into the cache keyed by the
hash of the code (:func:`~dropfoot.model.codegen.cache_dir`,
:func:`~dropfoot.model.codegen.source_key`, :func:`~dropfoot.model.codegen.compile_library`)
and loads it with ``casadi.external``. Without a C compiler, or when compiling fails, the
Function itself runs on casadi's evaluator (the same numbers, slower).
"""
from __future__ import annotations

from functools import lru_cache
from typing import Any

import casadi as ca

from dropfoot.model import codegen

__all__ = ["compiled_function"]


@lru_cache(maxsize=16)
def _load(name: str, source: str, compiler: str) -> Any:
    library = codegen.cache_dir() / f"{codegen.source_key(source)}.so"
    if not library.exists():
        codegen.compile_library(source, library, compiler)
    return ca.external(name, str(library))


def compiled_function(function: Any, compiled: bool = True) -> tuple[Any, str]:
    """``(callable, engine)``: ``function`` compiled and loaded (engine ``"compiled"``), or the
    Function itself (``"evaluator"``: ``compiled`` False, no C compiler, or a failed build)."""
    compiler = codegen.find_compiler() if compiled else None
    if compiler is None:
        return function, "evaluator"
    try:
        return _load(function.name(), codegen.generate_source(function), compiler), "compiled"
    except (RuntimeError, OSError):  # a broken tool chain: the same numbers, slower
        return function, "evaluator"
