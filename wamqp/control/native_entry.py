"""The tick's state-in entry: a :class:`RobotState` loaded and the generated tick run in
one CPython call.

``entry.c`` (shipped beside this module) is a small CPython extension, compiled once
per interpreter, numpy and compiler into the same cache as the tick library
(:func:`wamqp.control.native.build_library`) and independent of any scene: it is told,
at :func:`bind` time, where the tick function, its argument/result/work arrays and the
state buffer's fields lie. A call copies each state field with one ``memcpy`` and runs
the tick through its function pointer; the Python loading and the ``ctypes`` call it
replaces were a third of the planar tick (docs/performance.md). When the tick returned
0 and its report passes the controller's acceptance test — the report's sum finite
(so is every entry) and the QP violation at most ``tol`` — it also commits the memory
(``memory[:] = memory_next``); a report not accepted leaves the memory as it was.

Only the plain case is taken — aligned, native-endian, C-contiguous float64 arrays of
exactly the expected shapes (``None`` for optional fields) and a finite float stamp;
anything else returns :data:`LOAD_SLOW` before the tick runs, and the controller loads
the state in Python, which converts lists or other dtypes and names a wrong field.
Where no compiler or no ``Python.h`` exists, :func:`load_entry` returns ``None`` and
the controller takes that Python path every tick (same results, slower).
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import logging
import sys
import sysconfig
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Protocol

import numpy as np

from wamqp.control.native import CFunction, compile_cached, default_cache_dir, find_compiler
from wamqp.exceptions import CompileError

log = logging.getLogger("wamqp.native")

#: What a bound entry returns when the state is not the plain case (the tick not run).
LOAD_SLOW = -1

#: The extension's source (package data).
ENTRY_SOURCE = Path(__file__).with_name("entry.c")

#: Flags of the entry (its work is a few copies: no CPU-specific code needed).
ENTRY_CFLAGS = ("-O2", "-fPIC", "-shared")


class LoadRun(Protocol):
    """``load_run(state, dt_s)``: the tick's return code, or :data:`LOAD_SLOW`."""

    def __call__(self, state: object, dt_s: float, /) -> int: ...


@functools.cache
def load_entry(cache_dir: Path | None, compiler: str | None) -> ModuleType | None:
    """The compiled entry module, built once into the cache; ``None`` (and a log line
    saying why) where it cannot be built or loaded."""
    cc = compiler or find_compiler()
    include = Path(sysconfig.get_paths()["include"])
    if cc is None:
        return None
    if not (include / "Python.h").exists():
        log.info("no Python.h under %s: the tick loads its state in Python", include)
        return None
    includes = [f"-I{include}", f"-I{np.get_include()}"]
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    try:
        path = compile_cached(ENTRY_SOURCE.read_text(), cc, ENTRY_CFLAGS, includes, [],
                              cache_dir if cache_dir is not None else default_cache_dir(),
                              stem="wamqp_entry", suffix=suffix,
                              key_extra=(sys.version, np.__version__))
        spec = importlib.util.spec_from_file_location(
            "wamqp_entry", path, loader=importlib.machinery.ExtensionFileLoader(
                "wamqp_entry", str(path)))
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (CompileError, OSError, ImportError) as err:
        log.info("state-in entry unavailable (%s): the tick loads its state in Python", err)
        return None
    if module.LOAD_SLOW != LOAD_SLOW:
        raise CompileError(f"entry.c's LOAD_SLOW is {module.LOAD_SLOW}, not {LOAD_SLOW}")
    return module


def bind(entry: ModuleType, tick: CFunction, *, dt: np.ndarray,
         fields: tuple[tuple[str, np.ndarray, np.ndarray | None], ...],
         total: np.ndarray, violation: np.ndarray, tol: float, memory: np.ndarray,
         memory_next: np.ndarray) -> LoadRun:
    """``tick`` (a bound generated function) entered with a state.

    ``dt``: the one-entry view of the state buffer that gets ``dt_s``; ``fields``:
    ``(attribute, view, flag)`` — the :class:`RobotState` attribute, the view of the
    state buffer it is copied into (in the attribute's shape) and the one-entry view set
    to 1/0 when it is given/``None`` (``None``: the field is required). ``total`` and
    ``violation``: one-entry views of the report (its sum, the QP's violation), accepted
    when finite and at most ``tol``; ``memory_next`` is then copied into ``memory``
    (the tick's memory input and output). The arrays must stay alive as long as the
    returned callable: the caller owns both.
    """
    if memory.shape != memory_next.shape:
        raise CompileError("memory and memory_next differ in size")
    def address(view: np.ndarray) -> int:
        if view.dtype != np.float64 or not view.flags.c_contiguous:
            raise CompileError("entry views must be contiguous float64")
        return view.ctypes.data

    spec = tuple((attr, address(view), 0 if flag is None else address(flag),
                  tuple(int(n) for n in view.shape)) for attr, view, flag in fields)
    fn, arg, res, iw, w = tick.addresses()
    capsule = entry.bind(fn, arg, res, iw, w, address(dt), spec, address(total),
                         address(violation), float(tol), address(memory),
                         address(memory_next), memory.size)
    run: Callable[..., int] = functools.partial(entry.load_run, capsule)
    return run
