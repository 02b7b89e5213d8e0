"""Compile a CasADi function to a shared library once and load it from a cache.

    lib = compile_cached(fn, link_hpipm=True)
    lib.function(...)                # a casadi.external Function, called like ``fn``
    run = lib.bind(inputs, outputs)  # or: a ctypes fast path on preallocated numpy buffers
    lib.qp_info()                    # (status, iterations, res_stat, res_eq, res_ineq, res_comp)
    worker = lib.worker(run)         # with worker=True: the call on a POSIX thread of the library

The C source is generated with :meth:`casadi.Function.generate`, patched (see below), hashed
(SHA-256 of the final source plus the compiler command), and compiled with
``gcc -O1 -fPIC -shared`` into ``<cache>/<function name>_<hash16>.so``. The cache directory is
``$DSAM_CACHE_DIR`` or ``~/.cache/dsam_companion``. Compilation writes to a temporary file and
renames it into place under a file lock, so parallel test workers never load a half-written
library and only one of them compiles. Any change to the problem (vehicle, horizon, step,
solver options) changes the source and therefore the file name; start-up from a warm cache
does not call the compiler.

Patches of CasADi 3.8.2's generated HPIPM code (checked to apply exactly once, else
:class:`CodegenError`):

1. The generated conic wrapper returns failure for any non-zero HPIPM status, which makes the
   whole generated function report an error and lose its outputs. We replace that early return
   by storing the status, the iteration count and the four KKT residuals in a static array
   readable through an exported ``<name>_qp_info`` function, and let the function finish. The
   caller reads the status itself.
2. The generated code fills the HPIPM option struct field by field but leaves five fields
   (dual_gap_max, lam0_min, t0_min, t0_init, update_fact_exit) uninitialised on the stack: the
   solver's exit test then depends on garbage and fails on some calls with every residual tiny
   (this is the "first call after loading returns garbage" effect). We call HPIPM's
   ``d_ocp_qp_ipm_arg_set_default`` for the same mode before the generated assignments.

With ``worker=True`` the library also gets a worker thread of its own (:class:`NativeWorker`):
a POSIX thread, created by the library, that runs the function on bound buffers when told to
(its C source, ``native_worker.c``, ships with the package).
It runs no Python, so it never takes the GIL: a Python thread that only wraps a ctypes call
still takes the GIL to wake up and to report, and every such hand-over can stall the thread
that gave the GIL up (the companion's control thread) until the helper is scheduled on its own,
busy CPU.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

from .sched import time_sharing_thread

CASADI_DIR = Path(ca.__file__).resolve().parent
COMPILE_FLAGS = ("-O1", "-fPIC", "-shared", "-pthread")

# The worker thread of a compiled function NAME (appended to its generated source, with every
# NAME replaced by the function's name): shipped as package data. `done` is read without the
# mutex (an atomic with acquire/release order: the outputs written before it are visible to the
# reader that sees it set).
WORKER_C_RESOURCE = "native_worker.c"


def worker_source() -> str:
    """The C source of the worker thread, as appended to a generated source (NAME not replaced)."""
    return "\n" + resources.files(__package__).joinpath(WORKER_C_RESOURCE).read_text(encoding="utf-8")


_HPIPM_FAIL = re.compile(r"  if \(d\.return_status!=0\) \{\n    return -?\d+;\n  \}\n")
_HPIPM_MODE = re.compile(r"  p\.hpipm_options\.mode = (\d+);\n")
_HPIPM_SOLVE_CALL = "  casadi_hpipm_solve(&d, arg, res, iw, w);\n"


class CodegenError(RuntimeError):
    """Generating, compiling or loading the C code failed (no compiler, unexpected source...)."""


def cache_dir() -> Path:
    env = os.environ.get("DSAM_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "dsam_companion"


def have_compiler() -> bool:
    return shutil.which("gcc") is not None


def patch_hpipm_status(src: str, prefix: str) -> str:
    """Make the generated HPIPM call record its status instead of failing (see module doc)."""
    n_fail = len(_HPIPM_FAIL.findall(src))
    n_call = src.count(_HPIPM_SOLVE_CALL)
    if n_fail != 1 or n_call != 1:
        raise CodegenError(
            f"generated HPIPM code has an unexpected shape ({n_fail} status returns, {n_call} solve "
            "calls; expected 1 each): this CasADi version is not supported by the patch"
        )
    record = (
        "  dsam_qp_info_[0] = (double) d.return_status;\n"
        "  dsam_qp_info_[1] = (double) d.iter_count;\n"
        "  dsam_qp_info_[2] = d.res_stat;\n"
        "  dsam_qp_info_[3] = d.res_eq;\n"
        "  dsam_qp_info_[4] = d.res_ineq;\n"
        "  dsam_qp_info_[5] = d.res_comp;\n"
    )
    src = _HPIPM_FAIL.sub(lambda _m: record, src)
    # Fields of d_ocp_qp_ipm_arg that the generated code never assigns (dual_gap_max, lam0_min,
    # t0_min, t0_init, update_fact_exit) would be uninitialised stack memory: HPIPM then stops
    # converging on some calls (status 1 with all residuals tiny). Fill the struct with HPIPM's
    # own defaults for the same mode first; the generated assignments override them as before.
    modes = _HPIPM_MODE.findall(src)
    first = "  p.hpipm_options.mu0 = "
    if len(modes) != 1 or src.count(first) != 1:
        raise CodegenError("generated HPIPM option block has an unexpected shape; CasADi version unsupported")
    src = src.replace(
        first, f"  d_ocp_qp_ipm_arg_set_default((enum hpipm_mode) {modes[0]}, &p.hpipm_options);\n" + first
    )
    header = (
        "static double dsam_qp_info_[6] = {-1, -1, 0, 0, 0, 0};\n"
        f"CASADI_SYMBOL_EXPORT void {prefix}_qp_info(double* out) {{\n"
        "  int i;\n  for (i=0; i<6; ++i) out[i] = dsam_qp_info_[i];\n}\n"
    )
    # after the casadi headers/macros: just before the first function definition of the file
    anchor = "/* Configuration this file was compiled with */"
    if src.count(anchor) != 1:
        raise CodegenError("generated code lacks the expected anchor comment; CasADi version unsupported")
    return src.replace(anchor, header + anchor)


@dataclass
class CompiledFunction:
    """A compiled and loaded CasADi function (``function``) and its library path."""

    function: ca.Function
    path: Path
    has_qp_info: bool
    has_worker: bool = False
    _lib: ctypes.CDLL | None = None
    _info_buf: ctypes.Array | None = None
    _info_fn: object = None

    def __post_init__(self):
        if self.has_qp_info:
            # same path as casadi.external's dlopen: the loader returns the same handle, so the
            # static status struct is shared with the function casadi calls.
            self._lib = ctypes.CDLL(str(self.path))
            self._info_fn = getattr(self._lib, f"{self.function.name()}_qp_info")
            self._info_fn.restype = None
            self._info_buf = (ctypes.c_double * 6)()

    def bind(self, inputs: list[np.ndarray], outputs: list[np.ndarray]):
        """A zero-argument callable that evaluates the compiled function on fixed buffers.

        ``inputs``/``outputs`` are float64, C-contiguous numpy arrays holding the nonzeros of
        each argument in CasADi's column-major order (a dense n x m CasADi matrix is a C-ordered
        (m, n) numpy array). The caller writes new inputs into the arrays in place and reads the
        outputs after the call; the call itself costs a few microseconds of Python (ctypes),
        against tens for ``casadi.external``'s argument conversion. The callable returns the
        generated function's return code (0 on success)."""
        f = self.function
        if len(inputs) != f.n_in() or len(outputs) != f.n_out():
            raise ValueError("bind: one buffer per input and per output is required")
        for i, a in enumerate(inputs):
            _check_buffer(a, f.sparsity_in(i).nnz(), f"input {f.name_in(i)}")
        for i, a in enumerate(outputs):
            _check_buffer(a, f.sparsity_out(i).nnz(), f"output {f.name_out(i)}")
        lib = self._lib if self._lib is not None else ctypes.CDLL(str(self.path))
        name = f.name()
        work = getattr(lib, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        if work(*[ctypes.byref(v) for v in sz]) != 0:
            raise CodegenError(f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (v.value for v in sz)
        int_size = getattr(lib, f"{name}_casadi_int_size")()
        if int_size != 8:
            raise CodegenError(f"{name}: casadi_int is {int_size} bytes, the fast path expects 8")
        iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        w = np.zeros(max(sz_w, 1), dtype=np.float64)
        dptr = ctypes.POINTER(ctypes.c_double)
        arg = (dptr * max(sz_arg, 1))()
        res = (dptr * max(sz_res, 1))()
        for i, a in enumerate(inputs):
            arg[i] = a.ctypes.data_as(dptr)
        for i, a in enumerate(outputs):
            res[i] = a.ctypes.data_as(dptr)
        fn = getattr(lib, name)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        keep = (inputs, outputs, iw, w, arg, res, lib)  # keep every buffer alive with the closure
        a_p, r_p, iw_p, w_p = (ctypes.addressof(arg), ctypes.addressof(res), iw.ctypes.data, w.ctypes.data)

        def call() -> int:
            _ = keep
            return fn(a_p, r_p, iw_p, w_p, 0)

        call.pointers = (a_p, r_p, iw_p, w_p)  # for worker(): the same buffers
        return call

    def worker(self, call, cpus=None) -> NativeWorker:
        """A :class:`NativeWorker` running ``call`` (from :meth:`bind`) on its buffers, on
        ``cpus`` if given. The caller must not run ``call`` itself while the worker's call is
        in flight (they share the work arrays)."""
        if not self.has_worker:
            raise CodegenError(f"{self.path.name} was compiled without a worker (worker=True)")
        return NativeWorker(self.path, self.function.name(), call, cpus)

    def qp_info(self) -> tuple[int, int, float, float, float, float]:
        if not self.has_qp_info:
            raise CodegenError("this library has no QP status export")
        self._info_fn(self._info_buf)
        b = self._info_buf
        return int(b[0]), int(b[1]), b[2], b[3], b[4], b[5]


def _check_buffer(a: np.ndarray, nnz: int, what: str) -> None:
    if not isinstance(a, np.ndarray) or a.dtype != np.float64 or not a.flags.c_contiguous or a.size != nnz:
        raise ValueError(f"bind: {what} needs a C-contiguous float64 array of {nnz} numbers")


def _compile(src_path: Path, so_path: Path, link_hpipm: bool) -> None:
    cmd = ["gcc", *COMPILE_FLAGS, str(src_path), "-o", str(so_path), f"-I{CASADI_DIR / 'include'}"]
    if link_hpipm:
        cmd += [f"-L{CASADI_DIR}", "-lhpipm", "-lblasfeo", f"-Wl,-rpath,{CASADI_DIR}"]
    cmd += ["-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise CodegenError(f"gcc failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")


def compile_cached(
    fn: ca.Function, *, link_hpipm: bool = False, directory: Path | None = None, worker: bool = False
) -> CompiledFunction:
    """Generate, patch (HPIPM status), compile (once, cached by source hash) and load ``fn``;
    ``worker``: with a :class:`NativeWorker` of its own (see the module doc)."""
    if not have_compiler():
        raise CodegenError("gcc not found: use the interpreted mode (codegen=False)")
    name = fn.name()
    directory = Path(directory) if directory is not None else cache_dir()
    try:
        return _compile_cached(fn, name, directory, link_hpipm, worker)
    except OSError as exc:  # an unwritable or missing cache: say where, and how to move it
        raise CodegenError(
            f"compile cache {directory} is not usable ({exc}); set DSAM_CACHE_DIR to a writable directory"
        ) from exc


def _compile_cached(
    fn: ca.Function, name: str, directory: Path, link_hpipm: bool, worker: bool
) -> CompiledFunction:
    directory.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="dsam_codegen_") as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)  # casadi writes the generated file into the working directory
            fn.generate(f"{name}.c", {"with_header": False})
        finally:
            os.chdir(cwd)
        src = (Path(tmp) / f"{name}.c").read_text()
    has_qp = "casadi_hpipm_solve" in src
    if has_qp:
        src = patch_hpipm_status(src, name)
    if worker:
        src += worker_source().replace("NAME", name)
    key = hashlib.sha256((src + "\n" + " ".join(COMPILE_FLAGS) + str(link_hpipm)).encode()).hexdigest()[:16]
    so_path = directory / f"{name}_{key}.so"
    if not so_path.exists():
        lock_path = directory / f"{name}_{key}.lock"
        with open(lock_path, "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                if not so_path.exists():  # another process may have compiled it meanwhile
                    src_path = directory / f"{name}_{key}.c"
                    src_path.write_text(src)
                    tmp_so = directory / f".{name}_{key}.{os.getpid()}.so"
                    try:
                        _compile(src_path, tmp_so, link_hpipm)
                        os.replace(tmp_so, so_path)
                    finally:
                        with contextlib.suppress(FileNotFoundError):
                            tmp_so.unlink()
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    try:
        ext = ca.external(name, str(so_path))
    except RuntimeError as exc:  # pragma: no cover - a corrupt cache entry
        raise CodegenError(f"cannot load {so_path}: {exc}") from exc
    return CompiledFunction(function=ext, path=so_path, has_qp_info=has_qp, has_worker=worker)


class NativeWorker:
    """A compiled function's call on a POSIX thread created by its own library (see the module
    doc): ``submit()`` starts it, ``done()`` tells without waiting or locking, ``wait(timeout)``
    blocks without the GIL, ``result()`` gives (return code, call start, call end, the thread's
    CPU time in the call), times in s on ``time.perf_counter``'s clock (CLOCK_MONOTONIC).

    The thread runs under SCHED_OTHER whatever its creator runs under; ``cpus`` (if given) are
    applied to it, and, created by a real-time thread, it gets nice ``sched.HELPER_NICE``
    (:func:`dsam_companion.sched.time_sharing_thread`). ``close()`` (idempotent, also at garbage
    collection) waits for a call in flight and ends the thread."""

    def __init__(self, path: Path, name: str, call, cpus=None):
        lib = ctypes.CDLL(str(path))  # blocking calls: ctypes releases the GIL around them
        quick = ctypes.PyDLL(str(path))  # calls that never block (microseconds): keep the GIL
        vp = ctypes.c_void_p
        self._new = getattr(lib, f"{name}_worker_new")
        self._new.restype, self._new.argtypes = vp, [vp, vp, vp, vp]
        self._wait = getattr(lib, f"{name}_worker_wait")
        self._wait.restype, self._wait.argtypes = ctypes.c_int, [vp, ctypes.c_double]
        self._free = getattr(lib, f"{name}_worker_free")
        self._free.restype, self._free.argtypes = None, [vp]
        self._submit = getattr(quick, f"{name}_worker_submit")
        self._done = getattr(quick, f"{name}_worker_done")
        self._result = getattr(quick, f"{name}_worker_result")
        tid = getattr(quick, f"{name}_worker_tid")
        for f in (self._submit, self._done):
            f.restype, f.argtypes = ctypes.c_int, [vp]
        self._result.restype, self._result.argtypes = None, [vp, vp]
        tid.restype, tid.argtypes = ctypes.c_long, [vp]
        self._keep = (call, lib, quick)
        handle = self._new(*call.pointers)
        if not handle:
            raise CodegenError(f"{name}: could not start its worker thread")
        self._handle = handle
        self._out = np.zeros(4)
        self._out_p = self._out.ctypes.data
        self.native_id = int(tid(handle))  # 0 where the OS has no thread ids (not Linux)
        if self.native_id > 0:
            time_sharing_thread(cpus, tid=self.native_id)

    def _live(self):
        if not self._handle:
            raise RuntimeError("NativeWorker: closed")
        return self._handle

    def submit(self) -> None:
        if self._submit(self._live()) != 0:
            raise RuntimeError("NativeWorker.submit: the previous call is still running")

    def done(self) -> bool:
        return bool(self._done(self._live()))

    def wait(self, timeout_s: float | None) -> bool:
        """Whether the call is done, waiting up to ``timeout_s`` (None: as long as it takes)."""
        return bool(self._wait(self._live(), -1.0 if timeout_s is None else max(float(timeout_s), 0.0)))

    def result(self) -> tuple[int, float, float, float]:
        self._result(self._live(), self._out_p)
        o = self._out
        return int(o[0]), float(o[1]), float(o[2]), float(o[3])

    def close(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._free(handle)

    def __del__(self):
        self.close()


class FastFunction:
    """A CasADi function of dense float inputs evaluated on fixed numpy buffers, for hot loops:

        fast = FastFunction(fn)
        fast.inputs[0][:] = x      # write the inputs in place
        fast()                     # evaluate
        y = fast.outputs[0]        # read the outputs (overwritten by the next call)

    With gcc (``compiled=True``, the default) the function is compiled once into the cache
    (:func:`compile_cached`) and called through ctypes: about 1-3 us for a few thousand
    operations. Without a compiler it runs in CasADi's virtual machine through the zero-copy
    ``Function.buffer()`` interface, the same numbers at roughly ten times the cost (also, with a
    warning, when the cache cannot be written). ``compiled`` tells which one is in use. Inputs and outputs are flat column-major nonzeros (a dense n x m
    CasADi matrix is a C-ordered (m, n) array)."""

    def __init__(self, function: ca.Function, *, compiled: bool = True):
        for kind, n, sp in (
            ("input", function.n_in(), function.sparsity_in),
            ("output", function.n_out(), function.sparsity_out),
        ):
            for i in range(n):
                if not sp(i).is_dense():
                    raise ValueError(f"{function.name()}: {kind} {i} is not dense")
        self.function = function
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self.outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        call = None
        if compiled and have_compiler():
            try:
                call = compile_cached(function).bind(self.inputs, self.outputs)
            except CodegenError as exc:
                warnings.warn(
                    f"{function.name()}: not compiled ({exc}); evaluating it in CasADi's virtual machine",
                    RuntimeWarning,
                    stacklevel=2,
                )
        self.compiled = call is not None
        if call is not None:

            def evaluate() -> None:
                if call() != 0:
                    raise CodegenError(f"{function.name()}: the compiled function failed")

            self._call = evaluate
        else:
            buf, self._call = function.buffer()
            for i, a in enumerate(self.inputs):
                buf.set_arg(i, memoryview(a))
            for i, a in enumerate(self.outputs):
                buf.set_res(i, memoryview(a))
            self._buf = buf

    def __call__(self) -> None:
        self._call()
