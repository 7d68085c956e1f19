"""One-pose FK + J compiled to native code: the controller's hot path.

The numpy model is built for batches; for one pose its per-call overhead (hundreds of small
array operations) dominates. Here the CasADi expression of FK and J, with the parameters
folded in as constants, is generated as C, compiled once with the system C compiler into a
cached shared library, and called through ctypes with preallocated buffers.

Needs a C compiler (``cc``/``gcc``, or ``$CC``). Without one, :class:`CompiledFK` raises
:class:`CompilerUnavailable` and callers fall back to
:class:`~spfinger.kinematics.model.FingerModel`.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from spfinger.kinematics.errors import LoopClosureError, SpfingerError
from spfinger.kinematics.model import FingerModel

__all__ = ["CompiledFK", "CompilerUnavailable", "c_compiler", "generate_c"]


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
    return gen.dump()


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
        cache = _cache_dir()
        lib = cache / f"fkjac_{key}.so"
        if not lib.exists():
            cc = c_compiler()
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
        self._dll = ctypes.PyDLL(str(lib))
        fn = getattr(self._dll, name)
        real_p = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [ctypes.POINTER(real_p), ctypes.POINTER(real_p),
                       ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        fn.restype = ctypes.c_int
        work = getattr(self._dll, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        work(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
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
