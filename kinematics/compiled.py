"""FK and its Jacobians compiled to native code: the controller's and the fit's hot paths.

The numpy model is built for batches of many poses and any subset of tangents; its cost is
hundreds of small array operations a call. Two paths generate the CasADi expression of the
loops as C, compile it once with the system C compiler into a cached shared library and
call it through ctypes:

- :class:`CompiledFK`, one pose, ``X, ∂X/∂M`` with the parameters folded in as constants:
  the controller's per-cycle FK + J (a few µs);
- :class:`BatchFK`, a batch of poses with the parameters as inputs, ``X, ∂X/∂M, ∂X/∂p``
  (every one of the 51): a calibration's residuals and Jacobian at each trial geometry,
  one library per assembly mode.

Needs a C compiler (``cc``/``gcc``, or ``$CC``). Without one (or with ``SPFINGER_COMPILE=0``)
both raise :class:`CompilerUnavailable` and callers fall back to
:class:`~spfinger.kinematics.model.FingerModel`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from spfinger.kinematics.errors import LoopClosureError, SpfingerError
from spfinger.kinematics.model import FingerModel
from spfinger.kinematics.params import N_PARAMS

__all__ = ["BatchFK", "CompiledFK", "CompilerUnavailable", "batch_fk", "batch_fk_compiles",
           "c_compiler", "generate_c"]


class CompilerUnavailable(SpfingerError, RuntimeError):
    """No working C compiler: the compiled fast path cannot be built here."""


def c_compiler() -> str:
    """Path of the C compiler to use (``$CC``, else cc/gcc/clang on PATH)."""
    for cand in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if cand and shutil.which(cand):
            return shutil.which(cand)  # type: ignore[return-value]
    raise CompilerUnavailable("no C compiler found (set CC, or install gcc)")


def generate_c(model: FingerModel, name: str = "spfinger_fk_jac", real: str = "double"
               ) -> str:
    """C source of ``name(m) → (X, J)`` for this model (parameters as constants).

    Parameters
    ----------
    real : {"double", "float"}
        ``casadi_real``: double on a host, float for the microcontroller.
    """
    import casadi as ca

    from spfinger.kinematics.symbolic import fk_jacobian_function

    f = fk_jacobian_function(model.p, model.branches, name=name)
    opts = {"with_header": False, "casadi_real": real, "verbose": False,
            "with_mem": False, "main": False}
    gen = ca.CodeGenerator(f"{name}.c", opts)
    gen.add(f)
    code = gen.dump()
    return _single_precision(code) if real == "float" else code


#: a C floating literal not inside an identifier or a longer number
_FLOAT_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)"
                            r"(?![\w.])")
_MATH_CALL = re.compile(r"(?<![\w.])(sqrt|sin|cos|tan|asin|acos|atan|atan2|fabs|floor|ceil|"
                        r"exp|log|pow|fmin|fmax)\(")


def _single_precision(code: str) -> str:
    """CasADi's ``casadi_real float`` still writes double literals (``2.``) and calls the
    double functions (``sin``): on a Cortex-M4, whose FPU has no double, each is a software
    routine. Make them float (``2.f``, ``sinf``)."""
    code = _MATH_CALL.sub(r"\1f(", code)
    return _FLOAT_LITERAL.sub(r"\1f", code)


def _cache_dir() -> Path:
    base = os.environ.get("SPFINGER_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "spfinger")
    path = Path(base)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        path = Path(tempfile.gettempdir()) / "spfinger-cache"
        path.mkdir(parents=True, exist_ok=True)
    return path


def _turned_off() -> bool:
    return os.environ.get("SPFINGER_COMPILE", "1").strip().lower() in ("0", "no", "off",
                                                                      "false")


def _library_path(stem: str) -> Path:
    """Where the cache keeps the shared library ``stem``."""
    return _cache_dir() / f"{stem}.so"


def _batch_stem(branches: tuple[int, ...]) -> str:
    """The batch library's name for an assembly mode (see :func:`_batch_key`)."""
    return f"fkbatch_{_batch_key(branches)}"  # type: ignore[arg-type]


def _library(stem: str, source: Callable[[], str]) -> ctypes.PyDLL:
    """The shared library ``stem`` from the cache, compiled from ``source()`` first if it
    is not there (``source`` is called only then: generating C needs CasADi).

    ``SPFINGER_COMPILE=0`` in the environment turns the compiled paths off (the numpy
    model serves instead): a check of both paths, or a machine whose compiler misbehaves.
    """
    if _turned_off():
        raise CompilerUnavailable("compiled paths turned off (SPFINGER_COMPILE=0)")
    lib = _library_path(stem)
    cache = lib.parent
    if not lib.exists():
        cc = c_compiler()
        src = source()
        with tempfile.TemporaryDirectory(dir=cache) as tmp:
            c_file = Path(tmp) / "fk.c"
            c_file.write_text(src)
            out = Path(tmp) / "fk.so"
            proc = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", str(out),
                                   str(c_file), "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                raise CompilerUnavailable(
                    f"C compiler failed: {proc.stderr.strip().splitlines()[-1:]}")
            os.replace(out, lib)  # atomic: concurrent builders never see half a file
    # PyDLL: the call keeps the GIL. It is a few microseconds of C; releasing and
    # retaking the GIL around it (CDLL) doubled its cost inside an in-process CAN study
    try:
        return ctypes.PyDLL(str(lib))
    except OSError as exc:  # a library another machine's compiler left in a shared cache
        raise CompilerUnavailable(f"cannot load {lib}: {exc}") from None


def _work_sizes(dll: ctypes.PyDLL, name: str) -> tuple[int, int, int, int]:
    """CasADi's ``name_work``: sizes of the argument, result, integer and real work
    arrays of the generated function ``name`` (at least 1 each)."""
    work = getattr(dll, f"{name}_work")
    sz = [ctypes.c_longlong() for _ in range(4)]
    work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
    work(*[ctypes.byref(s) for s in sz])
    return tuple(max(int(s.value), 1) for s in sz)  # type: ignore[return-value]


class CompiledFK:
    """Compiled one-pose ``X, J = fk_jac(m)`` for a model.

    Parameters
    ----------
    model : FingerModel
        The model to compile; a later change of its parameters needs a new instance.

    Notes
    -----
    A motor triple that cannot close a loop yields NaN in the C code; this wrapper turns
    that into :class:`~spfinger.kinematics.errors.LoopClosureError` (via the numpy model, which
    names the loop and the gap).
    """

    def __init__(self, model: FingerModel) -> None:
        self.model = model
        name = "spfinger_fk_jac"
        src = generate_c(model, name)
        key = hashlib.sha256(src.encode()).hexdigest()[:16]
        self._dll = _library(f"fkjac_{key}", lambda: src)
        fn = getattr(self._dll, name)
        real_p = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [ctypes.POINTER(real_p), ctypes.POINTER(real_p),
                       ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        fn.restype = ctypes.c_int
        n_arg, n_res, n_iw, n_w = _work_sizes(self._dll, name)
        self._m = np.zeros(3)
        self._X = np.zeros(3)
        self._J = np.zeros((3, 3), order="F")  # CasADi stores matrices column-major
        self._iw = (ctypes.c_longlong * n_iw)()
        self._w = (ctypes.c_double * n_w)()
        self._arg = (real_p * n_arg)()
        self._res = (real_p * n_res)()
        self._arg[0] = self._m.ctypes.data_as(real_p)
        self._res[0] = self._X.ctypes.data_as(real_p)
        self._res[1] = self._J.ctypes.data_as(real_p)
        self._fn = fn
        self._call_args = (self._arg, self._res, ctypes.addressof(self._iw),
                           ctypes.addressof(self._w), 0)

    def tip_and_jacobian(self, motors: object) -> tuple[np.ndarray, np.ndarray]:
        """Fingertip (3,) mm and J = ∂X/∂M (3, 3) at one motor triple (3,)."""
        self._m[:] = motors
        self._fn(*self._call_args)
        X = self._X.copy()
        if X[0] != X[0] or X[1] != X[1] or X[2] != X[2]:  # NaN: some loop did not close
            self.model.evaluate(self._m)  # raises LoopClosureError with the details
            raise LoopClosureError(0, None, self._m.copy(), float("nan"))
        return X, np.ascontiguousarray(self._J)


# A loop over the poses of a batch around the generated one-pose functions: one ctypes
# call a batch. CasADi writes matrices column-major, so pose i's ∂X/∂p (3×51) lands as the
# (51, 3) block i of a C-ordered (n, 51, 3) array.
_BATCH_C = """
int spfinger_batch(int n, const casadi_real* M, const casadi_real* p, casadi_real* X,
                   casadi_real* J, casadi_real* D, casadi_int* iw, casadi_real* w) {
  const casadi_real* arg[2];
  casadi_real* res[3];
  int i;
  arg[1] = p;
  for (i = 0; i < n; ++i) {
    arg[0] = M + 3 * i;
    res[0] = X + 3 * i;
    if (J) {
      res[1] = J + 9 * i;
      res[2] = D + 3 * NP * i;
      if (spfinger_fk_all(arg, res, iw, w, 0)) return 1;
    } else if (spfinger_fk_tip(arg, res, iw, w, 0)) {
      return 1;
    }
  }
  return 0;
}
"""


def _batch_source(branches: tuple[int, int, int, int]) -> str:
    import casadi as ca

    from spfinger.kinematics.symbolic import fk_expressions

    m = ca.SX.sym("m", 3)
    p = ca.SX.sym("p", N_PARAMS)
    X, _ = fk_expressions(m, p, branches)
    opts = {"with_header": False, "casadi_real": "double", "verbose": False,
            "with_mem": False, "main": False}
    gen = ca.CodeGenerator("spfinger_batch.c", opts)
    gen.add(ca.Function("spfinger_fk_tip", [m, p], [X]))
    gen.add(ca.Function("spfinger_fk_all", [m, p],
                        [X, ca.jacobian(X, m), ca.jacobian(X, p)]))
    return gen.dump() + f"#define NP {N_PARAMS}\n" + _BATCH_C


def _batch_key(branches: tuple[int, int, int, int]) -> str:
    # what the generated code follows from, known without importing CasADi: the
    # expressions, the parameter vector's order and the loop around them
    h = hashlib.sha256(repr(tuple(branches)).encode() + _BATCH_C.encode())
    here = Path(__file__).parent
    for f in ("symbolic.py", "params.py", "compiled.py"):
        h.update((here / f).read_bytes())
    return h.hexdigest()[:16]


class BatchFK:
    """FK with ``∂X/∂M`` and ``∂X/∂p`` over a batch of poses, the parameters as inputs.

    One library serves every geometry of an assembly mode, so a fit compiles nothing
    while it steps: the first use on a machine compiles it (about 2 s), later ones load it
    from the cache. Use :func:`batch_fk`, which keeps one instance per mode.

    Parameters
    ----------
    branches : tuple of four ±1
        The assembly mode (``FingerModel.branches``).

    Notes
    -----
    Rows where a loop cannot close come back NaN (the loops' ``acos`` out of its domain);
    the numpy model says which loop and by how much, and holds such poses at their dead
    centre for a fit stepping through them.
    """

    def __init__(self, branches: tuple[int, int, int, int]) -> None:
        self.branches = tuple(int(b) for b in branches)
        self._dll = _library(_batch_stem(self.branches), lambda: _batch_source(self.branches))
        sizes = [_work_sizes(self._dll, n) for n in ("spfinger_fk_tip", "spfinger_fk_all")]
        n_iw, n_w = (max(sz[i] for sz in sizes) for i in (2, 3))
        self._iw = (ctypes.c_longlong * n_iw)()
        self._w = (ctypes.c_double * n_w)()
        fn = self._dll.spfinger_batch
        fn.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 7
        fn.restype = ctypes.c_int
        self._fn = fn

    def _run(self, p: np.ndarray, motors: np.ndarray, jacobians: bool
             ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        M = np.ascontiguousarray(motors, dtype=float).reshape(-1, 3)
        pv = np.ascontiguousarray(p, dtype=float)
        if pv.shape != (N_PARAMS,):
            raise ValueError(f"parameter vector of shape {pv.shape}, expected ({N_PARAMS},)")
        n = M.shape[0]
        X = np.empty((n, 3))
        J = np.empty((n, 3, 3)) if jacobians else None
        D = np.empty((n, N_PARAMS, 3)) if jacobians else None
        status = self._fn(n, M.ctypes.data, pv.ctypes.data, X.ctypes.data,
                          None if J is None else J.ctypes.data,
                          None if D is None else D.ctypes.data,
                          ctypes.addressof(self._iw), ctypes.addressof(self._w))
        if status:  # pragma: no cover - generated SX code has no failing branch
            raise RuntimeError("the compiled FK failed")
        if J is None or D is None:
            return X, None, None
        return X, J.transpose(0, 2, 1), D.transpose(0, 2, 1)

    def tips(self, p: np.ndarray, motors: np.ndarray) -> np.ndarray:
        """Fingertips (n, 3) mm of motor triples (n, 3) for parameter vector p (51,);
        NaN rows where a loop does not close."""
        return self._run(p, motors, False)[0]

    def tips_and_jacobians(self, p: np.ndarray, motors: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Fingertips (n, 3) mm, ``∂X/∂M`` (n, 3, 3) and ``∂X/∂p`` (n, 3, 51) (views on
        column-major blocks); NaN rows where a loop does not close."""
        X, J, D = self._run(p, motors, True)
        assert J is not None and D is not None
        return X, J, D


_BATCH: dict[tuple[int, ...], BatchFK | CompilerUnavailable] = {}


def batch_fk_compiles(branches: tuple[int, int, int, int]) -> bool:
    """Whether the first :func:`batch_fk` of this assembly mode will compile its library
    (a few seconds): neither loaded in this process nor in the cache, the compiled paths
    on and a compiler there. A caller can say so before the pause."""
    key = tuple(int(b) for b in branches)
    if _turned_off() or key in _BATCH:
        return False
    if _library_path(_batch_stem(key)).exists():
        return False
    try:
        c_compiler()
    except CompilerUnavailable:
        return False
    return True


def batch_fk(branches: tuple[int, int, int, int]) -> BatchFK:
    """The process's :class:`BatchFK` for an assembly mode (built on first use).

    Raises
    ------
    CompilerUnavailable
        No compiler, or the compiled paths turned off; remembered, so a process without a
        compiler tries once.
    """
    key = tuple(int(b) for b in branches)
    got = _BATCH.get(key)
    if got is None:
        try:
            got = BatchFK(key)  # type: ignore[arg-type]
        except CompilerUnavailable as exc:
            got = exc
        _BATCH[key] = got
    if isinstance(got, CompilerUnavailable):
        raise got
    return got
