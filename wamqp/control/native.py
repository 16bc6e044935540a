"""The native tick: the composed CasADi graph generated as C, compiled, bound to buffers.

:func:`build_library` writes the C of the given functions (CasADi's code generator;
the in-graph ``daqp`` conic becomes calls into the DAQP sources that ship with the
casadi wheel: ``include/daqp/*.h`` and ``libdaqpstat.a`` in its package directory;
patched to warm-start from the last multipliers, :func:`warm_start_daqp`, to leave
the free rows out, :func:`compact_daqp_rows`, and to report (and free) a failed DAQP
setup, :func:`free_failed_daqp_setup`; its ``fmin``/``fmax`` inline,
:func:`inline_min_max`; DAQP's allocations from a static arena, :data:`ARENA_SOURCE`),
compiles it once with ``gcc -O3 -march=native`` into a shared library cached under
``~/.cache/wamqp`` (``$WAMQP_CACHE_DIR``, ``$XDG_CACHE_HOME``) and keyed by the SHA-256
of the source, the compiler command, the CPU target ``-march=native`` resolves to and the
CasADi version (a cache shared by machines of different CPUs never hands one the other's
instructions). :class:`CFunction` binds
one generated function to fixed numpy buffers so that a call is one ``ctypes`` call
(the controller enters the tick through :mod:`wamqp.control.native_entry` instead
where it can).
The library is opened with :class:`ctypes.PyDLL` — the call keeps the GIL, so two
threads never enter the generated code (whose solver memory is a static pool) at once.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from wamqp.exceptions import CompileError

log = logging.getLogger("wamqp.native")

CFLAGS = ("-O3", "-fPIC", "-shared", "-fno-math-errno")
#: Given when the compiler takes them (a build that fails naming one is redone without):
#: ``-fno-semantic-interposition`` (gcc ≥ 5, clang ≥ 11) — the generated helpers
#: (``casadi_sq``, ``casadi_fmax``, ``casadi_copy`` ...) are global functions of a shared
#: library, which gcc otherwise calls through the PLT and never inlines (every call
#: spills the caller's registers); ``-march=native`` — this CPU's vector instructions
#: (the library is built where it runs; docs/performance.md: the Baxter tick 12–14 %
#: faster with ``-O3 -march=native`` than ``-O2``, the planar one 3 %).
OPTIONAL_CFLAGS = ("-fno-semantic-interposition", "-march=native")

#: CasADi's ``casadi_fmax``/``casadi_fmin`` return libm's ``fmax``/``fmin``, which gcc
#: keeps as calls (inline ``maxsd`` would not return the other argument when one is
#: NaN); the same rule written out, which it inlines: C99's ``fmax(x, y)`` is ``x`` when
#: ``x > y`` or ``y`` is NaN, else ``y`` (``y`` when ``x`` is NaN, NaN when both are).
_MIN_MAX = (("  return fmax(x, y);\n", "  return x > y || y != y ? x : y;\n"),
            ("  return fmin(x, y);\n", "  return x < y || y != y ? x : y;\n"))

#: CasADi 3.8's generated DAQP call rebuilds DAQP's working set empty every call and
#: ignores ``lam_x0``/``lam_a0``. DAQP's ``setup_daqp`` activates every constraint whose
#: ``sense`` has the ACTIVE bit (1; LOWER = 2 for a lower bound), so marking the
#: previous solution's active set there warm-starts the solve, as ``daqp.Model`` does.
_DAQP_SENSE = """  for (i=0;i<p_qp->na;++i) {
    d->daqp.sense[p_qp->nx+i] = d_qp->lba[i]==d_qp->uba[i] ? 5 : 0;
  }
"""
_DAQP_WARM_START = _DAQP_SENSE + """  /* wamqp: warm start (lam < 0: lower bound) */
  if (d_qp->lam_x0) for (i=0;i<p_qp->nx;++i)
    if (d_qp->lam_x0[i]!=0 && !(d->daqp.sense[i]&1))
      d->daqp.sense[i] |= d_qp->lam_x0[i]<0 ? 3 : 1;
  if (d_qp->lam_a0) for (i=0;i<p_qp->na;++i)
    if (d_qp->lam_a0[i]!=0 && !(d->daqp.sense[p_qp->nx+i]&1))
      d->daqp.sense[p_qp->nx+i] |= d_qp->lam_a0[i]<0 ? 3 : 1;
"""


#: DAQP's per-solve allocations from a static arena (``daqp_arena.c``, package data):
#: CasADi's generated call sets DAQP up and frees it on every solve, ≈ 20 malloc/free
#: pairs a tick; the library is linked with :data:`ARENA_LDFLAGS` so that every
#: ``malloc``/``free`` of the generated code and of the DAQP archive goes to the
#: arena's, which hands out blocks from a static buffer and starts over when the last
#: one is freed (a request that does not fit goes to the real ``malloc``).
ARENA_SOURCE = Path(__file__).with_name("daqp_arena.c")
ARENA_LDFLAGS = ("-Wl,--wrap=malloc,--wrap=free",)


def warm_start_daqp(source: str) -> str:
    """The generated source with DAQP warm-started from ``lam_x0``/``lam_a0``.

    Unchanged (cold DAQP, still correct) when the generated code is not the one this
    patch was written against.
    """
    if source.count(_DAQP_SENSE) != 1:
        return source
    return source.replace(_DAQP_SENSE, _DAQP_WARM_START)


#: A row whose bounds are both at least this far out (wamqp's ``INF`` is 1e20: an
#: inactive candidate's rows, the convergence row without a gradient) is free.
FREE_ROW_BOUND = 1e19

#: Lines of CasADi 3.8's generated DAQP call the compaction below hooks into: after the
#: bounds are copied, where ``f`` is set, the multipliers copied back, the cost stored.
_DAQP_ROWS = ("  casadi_copy(d_qp->uba, p_qp->na, d->daqp.bupper+p_qp->nx);\n",
              "  d->daqp.f = (casadi_real*) (d_qp->g);\n",
              "  casadi_copy(d->res.lam, p_qp->nx, d_qp->lam_x);\n",
              "  casadi_copy(d->res.lam+p_qp->nx, p_qp->na, d_qp->lam_a);\n",
              "  if (d_qp->f) *d_qp->f = d->res.fval;\n")
#: The free rows left out of DAQP's problem: the kept rows of ``A`` (row-major after
#: CasADi's transposing densify), their bounds and senses moved up in place, ``m``
#: shrunk; their multipliers scattered back afterwards (a free row's is 0). Then the
#: decoupled variables: ``j`` with ``H_jj > 0``, no other entry in row or column ``j``
#: of ``H`` and a zero in every kept row, solved alone, ``x_j = clamp(−g_j / H_jj, lb_j,
#: ub_j)``, multiplier ``−(H_jj x_j + g_j)`` when clamped (DAQP's sign: < 0 at a lower
#: bound), else 0; the others' columns of ``H`` and ``A``, bounds and senses moved up,
#: ``n`` shrunk (at least one variable stays, DAQP needs one); ``x`` and the bound
#: multipliers scattered back after the solve.
_FREE = f"d_qp->lba[i]<=-{FREE_ROW_BOUND:g} && d_qp->uba[i]>={FREE_ROW_BOUND:g}"
_DAQP_COMPACT = (_DAQP_ROWS[0] + f"""  /* wamqp: free rows left out */
  casadi_int wamqp_kept[p_qp->na > 0 ? p_qp->na : 1], wamqp_nk = 0, wamqp_k;
  for (i=0;i<p_qp->na;++i) {{
    if ({_FREE}) continue;
    if (wamqp_nk!=i) {{
      for (wamqp_k=0;wamqp_k<p_qp->nx;++wamqp_k)
        d->daqp.A[wamqp_nk*p_qp->nx+wamqp_k] = d->daqp.A[i*p_qp->nx+wamqp_k];
      d->daqp.blower[p_qp->nx+wamqp_nk] = d->daqp.blower[p_qp->nx+i];
      d->daqp.bupper[p_qp->nx+wamqp_nk] = d->daqp.bupper[p_qp->nx+i];
      d->daqp.sense[p_qp->nx+wamqp_nk] = d->daqp.sense[p_qp->nx+i];
    }}
    wamqp_kept[wamqp_nk++] = i;
  }}
  d->daqp.m = p_qp->nx + wamqp_nk;
""", """  /* wamqp: decoupled variables solved alone */
  casadi_int wamqp_var[p_qp->nx], wamqp_nv = 0, wamqp_nx = p_qp->nx, wamqp_j;
  casadi_real wamqp_f[p_qp->nx], wamqp_xs[p_qp->nx], wamqp_ls[p_qp->nx], wamqp_fx = 0;
  for (i=0;i<wamqp_nx;++i) wamqp_f[i] = d_qp->g ? d_qp->g[i] : 0;  /* NULL: zeros */
  for (i=0;i<wamqp_nx;++i) {
    casadi_real h = d->daqp.H[i*wamqp_nx+i];
    int coupled = !(h > 0);
    for (wamqp_k=0;wamqp_k<wamqp_nx && !coupled;++wamqp_k)
      coupled = wamqp_k!=i
        && (d->daqp.H[i*wamqp_nx+wamqp_k]!=0 || d->daqp.H[wamqp_k*wamqp_nx+i]!=0);
    for (wamqp_k=0;wamqp_k<wamqp_nk && !coupled;++wamqp_k)
      coupled = d->daqp.A[wamqp_k*wamqp_nx+i]!=0;
    wamqp_xs[i] = 0;
    wamqp_ls[i] = 0;
    if (coupled || (wamqp_nv==0 && i==wamqp_nx-1)) {
      wamqp_var[wamqp_nv++] = i;
      continue;
    }
    casadi_real x = -wamqp_f[i]/h;
    int clamped = 0;
    if (x < d_qp->lbx[i]) { x = d_qp->lbx[i]; clamped = 1; }
    if (x > d_qp->ubx[i]) { x = d_qp->ubx[i]; clamped = 1; }
    wamqp_xs[i] = x;
    if (clamped) wamqp_ls[i] = -(h*x + wamqp_f[i]);
    wamqp_fx += (0.5*h*x + wamqp_f[i])*x;
  }
  if (wamqp_nv<wamqp_nx) {
    for (i=0;i<wamqp_nv;++i)
      for (wamqp_k=0;wamqp_k<wamqp_nv;++wamqp_k)
        d->daqp.H[i*wamqp_nv+wamqp_k] = d->daqp.H[wamqp_var[i]*wamqp_nx+wamqp_var[wamqp_k]];
    for (i=0;i<wamqp_nk;++i)
      for (wamqp_k=0;wamqp_k<wamqp_nv;++wamqp_k)
        d->daqp.A[i*wamqp_nv+wamqp_k] = d->daqp.A[i*wamqp_nx+wamqp_var[wamqp_k]];
    for (i=0;i<wamqp_nv;++i) {
      d->daqp.blower[i] = d->daqp.blower[wamqp_var[i]];
      d->daqp.bupper[i] = d->daqp.bupper[wamqp_var[i]];
      d->daqp.sense[i] = d->daqp.sense[wamqp_var[i]];
    }
    for (i=0;i<wamqp_nk;++i) {
      d->daqp.blower[wamqp_nv+i] = d->daqp.blower[wamqp_nx+i];
      d->daqp.bupper[wamqp_nv+i] = d->daqp.bupper[wamqp_nx+i];
      d->daqp.sense[wamqp_nv+i] = d->daqp.sense[wamqp_nx+i];
    }
  }
  for (i=0;i<wamqp_nv;++i) wamqp_f[i] = wamqp_f[wamqp_var[i]];
  d->daqp.n = wamqp_nv;
  d->daqp.ms = wamqp_nv;
  d->daqp.m = wamqp_nv + wamqp_nk;
  d->daqp.f = wamqp_f;
""", """  /* wamqp: x and the bound multipliers back in their places */
  for (i=wamqp_nv;i-->0;) d_qp->x[wamqp_var[i]] = d_qp->x[i];
  for (i=0,wamqp_j=0;i<wamqp_nx;++i) {
    if (wamqp_j<wamqp_nv && wamqp_var[wamqp_j]==i) { ++wamqp_j; continue; }
    d_qp->x[i] = wamqp_xs[i];
  }
  if (d_qp->lam_x) {
    for (i=0;i<wamqp_nx;++i) d_qp->lam_x[i] = wamqp_ls[i];
    for (i=0;i<wamqp_nv;++i) d_qp->lam_x[wamqp_var[i]] = d->res.lam[i];
  }
""", """  if (d_qp->lam_a) {
    for (i=0;i<p_qp->na;++i) d_qp->lam_a[i] = 0;
    for (i=0;i<wamqp_nk;++i) d_qp->lam_a[wamqp_kept[i]] = d->res.lam[wamqp_nv+i];
  }
""", "  if (d_qp->f) *d_qp->f = d->res.fval + wamqp_fx;\n")


def compact_daqp_rows(source: str) -> str:
    """The generated source with DAQP solving only the rows that are not free and the
    variables that are not decoupled.

    DAQP's setup transforms every row of ``A`` whatever its sense (``update_M``, cost
    ``m n²``) and factors ``H`` (``n³``); its search for a violated constraint visits
    each row: an inactive candidate's rows (both bounds ``±INF``) cost as much as an
    active one's, and its force slack, then in no kept row, is one more variable. The
    solution is the same: a decoupled variable's problem is separate from the rest's.
    Unchanged (still correct, the whole QP solved) when the generated code is not the
    one this patch was written against.
    """
    if any(source.count(piece) != 1 for piece in _DAQP_ROWS):
        return source
    for old, new in zip(_DAQP_ROWS, _DAQP_COMPACT, strict=True):
        source = source.replace(old, new)
    return source


#: CasADi 3.8's generated DAQP call returns at once when ``setup_daqp`` fails
#: (``activate_constraints`` refusing a warm start whose active rows are dependent, for
#: one), and two things went wrong then. The caller reads ``success`` of a struct on its
#: stack that nothing had set, so the solve could count as a success with ``x`` whatever
#: the output buffer held (the controller's violation test is what stood between that
#: and a command). And DAQP frees only its iterates on that path: the LDP's arrays
#: (``M``, ``Rinv``, the bounds' transforms) leaked, and :data:`ARENA_SOURCE` would never
#: start over. The patch frees them and reports the failure.
_DAQP_SETUP_FAILED = ("  flag = setup_daqp(&d->daqp,&d->work,&(d->res.setup_time));\n"
                      "  if (flag<0) return 1;\n")


def free_failed_daqp_setup(source: str) -> str:
    """The generated source freeing DAQP's LDP arrays and reporting the solve failed
    when DAQP's setup fails (``free_daqp_ldp`` is a no-op on arrays already freed).
    Unchanged where the generated code is not the one this patch was written against."""
    if source.count(_DAQP_SETUP_FAILED) != 1:
        return source
    return source.replace(_DAQP_SETUP_FAILED, _DAQP_SETUP_FAILED.replace(
        "  if (flag<0) return 1;\n",
        "  if (flag<0) {  /* wamqp: a failed setup, freed and reported */\n"
        "    free_daqp_ldp(&d->work);\n"
        "    d_qp->success = 0;\n"
        "    return 1;\n"
        "  }\n"))


def inline_min_max(source: str) -> str:
    """The generated source with ``casadi_fmax``/``casadi_fmin`` as inline comparisons.

    The same values as libm's, NaN rule included (tests/test_compiled.py); the box
    distance of a spatial scene takes hundreds of them per capsule. Unchanged where the
    generated code is not the one this patch was written against.
    """
    for old, new in _MIN_MAX:
        if source.count(old) == 1:
            source = source.replace(old, new)
    return source


def casadi_dir() -> Path:
    """The casadi wheel's package directory (DAQP headers and static library)."""
    return Path(ca.__file__).resolve().parent


def default_cache_dir() -> Path:
    """``$WAMQP_CACHE_DIR`` or ``$XDG_CACHE_HOME/wamqp`` or ``~/.cache/wamqp``."""
    env = os.environ.get("WAMQP_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "wamqp"


def find_compiler() -> str | None:
    """``$CC``, else ``gcc``, else ``cc`` on the PATH; ``None`` when there is none."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return cc
    return shutil.which("gcc") or shutil.which("cc")


def build_library(functions: list[ca.Function], cache_dir: Path | None = None,
                  compiler: str | None = None) -> Path:
    """Generate C for ``functions``, compile once into the cache; the ``.so`` path.

    The file name is the SHA-256 of the source and the compiler command, written via a
    temporary file and an atomic rename so concurrent builds never see a partial file.
    A compiler that rejects some of :data:`OPTIONAL_CFLAGS` builds without them. With
    DAQP linked in, its per-solve allocations come from a static arena
    (:data:`ARENA_SOURCE`, linked with :data:`ARENA_LDFLAGS`); a toolchain that cannot
    wrap ``malloc`` builds without it.
    """
    cc = compiler or find_compiler()
    if cc is None:
        raise CompileError("no C compiler (set $CC or install gcc)")
    cg = ca.CodeGenerator("wamqp_tick.c", {"with_header": False, "casadi_real": "double",
                                           "casadi_int": "long long int"})
    for f in functions:
        cg.add(f)
    source = inline_min_max(free_failed_daqp_setup(compact_daqp_rows(warm_start_daqp(
        cg.dump()))))
    pkg = casadi_dir()
    daqp_lib = pkg / "libdaqpstat.a"
    includes = [f"-I{pkg / 'include'}"]
    archives = [str(daqp_lib)] if "daqp/api.h" in source else []
    if archives and not daqp_lib.exists():
        raise CompileError(f"the generated tick needs DAQP, but {daqp_lib} is missing")
    cache = cache_dir if cache_dir is not None else default_cache_dir()
    if archives:
        try:
            return _compile_optional(source + ARENA_SOURCE.read_text(), cc,
                                     (*CFLAGS, *OPTIONAL_CFLAGS, *ARENA_LDFLAGS), includes,
                                     archives, cache)
        except (CompileError, OSError) as err:
            log.info("DAQP's allocations stay with malloc (the arena did not build: %s)",
                     str(err)[-300:])
    return _compile_optional(source, cc, (*CFLAGS, *OPTIONAL_CFLAGS), includes, archives,
                             cache)


def _compile_optional(source: str, cc: str, flags: tuple[str, ...], includes: list[str],
                      archives: list[str], cache: Path) -> Path:
    """:func:`compile_cached`, again without each of :data:`OPTIONAL_CFLAGS` the compiler names
    as rejected (it may name one at a time)."""
    while True:
        try:
            return compile_cached(source, cc, flags, includes, archives, cache)
        except CompileError as err:
            rejected = [f for f in OPTIONAL_CFLAGS if f in flags and f in str(err)]
            if not rejected:
                raise
        flags = tuple(f for f in flags if f not in rejected)


@functools.cache
def native_target(cc: str) -> str:
    """What ``-march=native`` means to ``cc`` on this machine: the driver's ``-###``
    listing of the compile it would run (gcc: ``-march=<cpu>`` and every ``-m<feature>``;
    clang: ``-target-cpu``/``-target-feature``). "" when the compiler cannot say."""
    try:
        proc = subprocess.run([cc, "-march=native", "-###", "-E", "-x", "c", os.devnull],
                              capture_output=True, text=True, timeout=60, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return proc.stderr if proc.returncode == 0 else ""


def compile_cached(source: str, cc: str, flags: tuple[str, ...], includes: list[str],
                   archives: list[str], cache: Path, *, stem: str = "wamqp_tick",
                   suffix: str = ".so", key_extra: tuple[str, ...] = ()) -> Path:
    """``source`` compiled with ``flags`` into ``cache``, once: the file
    (``<stem>_<key><suffix>``) is named by the SHA-256 of all of it, of the CPU target
    ``-march=native`` stands for and of ``key_extra``."""
    target = native_target(cc) if "-march=native" in flags else ""
    key = hashlib.sha256("\n".join([source, cc, *flags, *includes, *archives, target,
                                    ca.__version__, *key_extra]).encode())
    lib = cache / f"{stem}_{key.hexdigest()[:24]}{suffix}"
    if lib.exists():
        return lib
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        src = Path(tmp) / f"{stem}.c"
        src.write_text(source)
        out = Path(tmp) / lib.name
        try:
            proc = subprocess.run([cc, *flags, *includes, "-o", str(out), str(src), *archives,
                                   "-lm"], capture_output=True, text=True, timeout=300,
                                  check=False)
        except (OSError, subprocess.TimeoutExpired) as err:
            raise CompileError(f"{cc} failed to run: {err}") from err
        if proc.returncode != 0:
            raise CompileError(f"{cc} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        os.replace(out, lib)
    return lib


class CFunction:
    """One generated CasADi function bound to fixed numpy input/output buffers.

    ``inputs``/``outputs`` are float64 C-contiguous arrays whose sizes match the
    function's (dense) arguments; they are bound once and must not be reallocated.
    Calling costs one ``ctypes`` call (~1 µs) plus the generated code.
    """

    def __init__(self, lib: ctypes.PyDLL, f: ca.Function, inputs: list[np.ndarray],
                 outputs: list[np.ndarray]) -> None:
        if len(inputs) != f.n_in() or len(outputs) != f.n_out():
            raise CompileError(f"{f.name()}: wrong number of buffers")
        for i, arr in enumerate(inputs):
            self._check(arr, f.nnz_in(i), f"{f.name()} input {f.name_in(i)}")
        for i, arr in enumerate(outputs):
            self._check(arr, f.nnz_out(i), f"{f.name()} output {f.name_out(i)}")
        self.inputs, self.outputs = inputs, outputs
        fn = getattr(lib, f.name())
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                       ctypes.c_int]
        self._fn = fn
        n_arg, n_res = max(f.sz_arg(), f.n_in()), max(f.sz_res(), f.n_out())
        self._arg = (ctypes.c_void_p * n_arg)(*[a.ctypes.data for a in inputs])
        self._res = (ctypes.c_void_p * n_res)(*[a.ctypes.data for a in outputs])
        self._iw = np.zeros(max(f.sz_iw(), 1), dtype=np.int64)
        self._w = np.zeros(max(f.sz_w(), 1), dtype=np.float64)
        self._args = (ctypes.cast(self._arg, ctypes.c_void_p),
                      ctypes.cast(self._res, ctypes.c_void_p),
                      ctypes.c_void_p(self._iw.ctypes.data),
                      ctypes.c_void_p(self._w.ctypes.data), 0)
        #: The call itself, for a hot loop: the foreign function with its arguments
        #: bound (``restype`` int: 0 on success), without this object's method frame
        #: (planar tick, paired replays of 1000 states: 16.39 vs 16.59 and 16.91 vs
        #: 17.15 µs median against calling the object).
        self.call = functools.partial(fn, *self._args)

    def addresses(self) -> tuple[int, int, int, int, int]:
        """The function's address and those of its bound ``arg``, ``res``, ``iw`` and
        ``w`` arrays (kept alive by this object), for a native caller."""
        fn = ctypes.cast(self._fn, ctypes.c_void_p).value
        arg = ctypes.addressof(self._arg)
        res = ctypes.addressof(self._res)
        assert fn is not None
        return fn, arg, res, self._iw.ctypes.data, self._w.ctypes.data

    @staticmethod
    def _check(arr: np.ndarray, nnz: int, what: str) -> None:
        if arr.dtype != np.float64 or not arr.flags.c_contiguous or arr.size != nnz:
            raise CompileError(f"{what}: need a contiguous float64 buffer of {nnz} entries")

    def __call__(self) -> int:
        """Evaluate on the bound buffers; 0 on success."""
        return int(self.call())


