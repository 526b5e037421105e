"""The compiled double-integrator LQR kernel (``di_lqr_kernel.c``): build once, cache, load with ctypes.

Why C and ctypes rather than ``torch.utils.cpp_extension``: the kernel needs no torch headers, so the system
C compiler builds it in about a second (a torch extension spends tens of seconds on its headers alone), and
loading it needs nothing beyond the standard library. The shared object is cached under
``$GTN_KERNEL_CACHE`` (default ``$XDG_CACHE_HOME/gtn_torch`` or ``~/.cache/gtn_torch``), keyed by the source,
the compiler, its flags and the CPU's instruction-set flags (the build is ``-march=native``).

When no compiler is found, the build fails, or ``GTN_NATIVE=0`` is set, :func:`kernel` returns ``None`` and
the callers use their pure-torch paths (same recursion, same results to rounding). Pure torch, no MuJoCo.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

import torch

__all__ = ["available", "check_scan", "di_lqr", "kernel", "spd_inverse"]

_SOURCE = Path(__file__).with_name("di_lqr_kernel.c")
_FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-shared", "-fPIC", "-std=gnu11")
# Largest d (and check / inverse size k) the kernel takes: its work arrays are on the stack (KMAX in the C file).
MAX_DIM = 16
_state: dict = {}


def _cache_dir() -> Path:
    if os.environ.get("GTN_KERNEL_CACHE"):
        return Path(os.environ["GTN_KERNEL_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gtn_torch"


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line
    except OSError:
        pass
    return platform.processor()


def _build() -> ctypes.CDLL | None:
    cc = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        return None
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    src = _SOURCE.read_bytes()
    key = hashlib.sha256(
        b"\0".join([src, cc.encode(), version.encode(), " ".join(_FLAGS).encode(), _cpu_flags().encode()])
    ).hexdigest()[:16]
    out = _cache_dir() / f"di_lqr_{platform.machine()}_{key}.so"
    if not out.exists():
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=out.parent)
            os.close(fd)
        except OSError as e:
            warnings.warn(f"gtn_torch: cannot write the LQR kernel cache ({e}); using the pure-torch path",
                          RuntimeWarning, stacklevel=3)  # fmt: skip
            return None
        try:
            res = subprocess.run(
                [cc, *_FLAGS, str(_SOURCE), "-o", tmp, "-lm"], capture_output=True, text=True, timeout=120
            )
            if res.returncode != 0:
                warnings.warn(
                    f"gtn_torch: building the LQR kernel with {cc} failed; using the pure-torch path:\n"
                    f"{res.stderr[-2000:]}",
                    RuntimeWarning,
                    stacklevel=3,
                )
                return None
            os.replace(tmp, out)  # atomic: concurrent builders never load a half-written file
        except (OSError, subprocess.SubprocessError):
            return None
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    try:
        lib = ctypes.CDLL(str(out))
    except OSError:
        return None
    i64, f64p, dbl = ctypes.c_int64, ctypes.POINTER(ctypes.c_double), ctypes.c_double
    lib.gtn_di_lqr.restype = ctypes.c_int
    lib.gtn_di_lqr.argtypes = [i64, i64, i64, ctypes.c_int, f64p, f64p, f64p, dbl, dbl, dbl, f64p, f64p, f64p,
                               ctypes.POINTER(i64)]  # fmt: skip
    lib.gtn_check_symmetric.restype = ctypes.c_int
    lib.gtn_check_symmetric.argtypes = [i64, i64, f64p, i64, i64, dbl, ctypes.c_int, ctypes.POINTER(ctypes.c_uint8),
                                        f64p, ctypes.POINTER(i64)]  # fmt: skip
    lib.gtn_spd_inverse.restype = ctypes.c_int
    lib.gtn_spd_inverse.argtypes = [i64, i64, f64p, f64p, ctypes.POINTER(i64)]
    return lib


def kernel() -> ctypes.CDLL | None:
    """The loaded kernel library, built on first use; ``None`` where unavailable (see the module docstring)."""
    if "lib" not in _state:
        _state["lib"] = None if os.environ.get("GTN_NATIVE", "1") == "0" else _build()
    return _state["lib"]


def available() -> bool:
    """Whether the compiled kernel can be used on this machine."""
    return kernel() is not None


def _ptr(t: torch.Tensor):
    return ctypes.cast(t.data_ptr(), ctypes.POINTER(ctypes.c_double))


def di_lqr(
    W: torch.Tensor,
    mu: torch.Tensor,
    x0: torch.Tensor,
    dt: float,
    r: float,
    vel_weight: float,
    gains: bool,
    lib: ctypes.CDLL | None = None,
    cov: bool = False,
):
    """Run the kernel on CPU float64 inputs ``W (N, T, d, d)``, ``mu (N, T, d)``, ``x0 (N, 2d)`` (no grad).

    ``W`` holds the weights (precisions; symmetrised as read), or with ``cov`` the covariances (inverted
    by Cholesky as read, lower triangle). Returns ``(X (N, T, 2d), U (N, T-1, d), Kb (N, T-1, d, 2d+1) or
    None, fail)``: ``fail`` is ``None``, or ``("covariance", i)`` / ``("hessian", i)`` for a problem ``i`` whose
    covariance / ``R + B^T P B`` is not positive definite. ``lib``: the library (default :func:`kernel`), so
    a solution's deferred gains use the build that solved it.
    """
    lib = kernel() if lib is None else lib
    if lib is None:
        raise RuntimeError("gtn_torch: the native LQR kernel is not available")
    N, T, d, _ = W.shape
    n = 2 * d
    W, mu, x0 = (v.detach().contiguous() for v in (W, mu, x0))
    X = torch.empty(N, T, n, dtype=torch.float64)
    U = torch.empty(N, T - 1, d, dtype=torch.float64)
    Kb = torch.empty(N, T - 1, d, n + 1, dtype=torch.float64) if gains else None
    bad = ctypes.c_int64(-1)
    kp = _ptr(Kb) if gains else ctypes.POINTER(ctypes.c_double)()
    rc = lib.gtn_di_lqr(N, T, d, int(cov), _ptr(W), _ptr(mu), _ptr(x0), dt, r, vel_weight, _ptr(X), _ptr(U), kp, bad)
    if rc < 0:
        raise MemoryError("gtn_torch: the native LQR kernel could not allocate its scratch buffer")
    fail = {0: None, 1: "hessian", 2: "covariance"}[rc]
    return X, U, Kb, (None if fail is None else (fail, int(bad.value)))


def check_scan(flat: torch.Tensor, start: int, chunk: int, rtol: float, definite: str | None, bad: torch.Tensor):
    """One scan of :func:`gtn_torch.control.riccati.check_symmetric` over CPU float64 contiguous matrices
    ``flat (nmat, k, k)`` from matrix ``start`` (a chunk boundary) on, in chunks of ``chunk``.

    Returns ``("ok", None, None)``; ``("asym", tol, None)`` for a chunk holding an asymmetric matrix; or
    ``("chol", tol, stop)`` when the Cholesky of ``M + shift I`` failed for some matrices of the chunk that
    ends at ``stop`` (flagged in the ``(nmat,)`` uint8 tensor ``bad``, zero elsewhere in the scanned range).
    """
    lib = kernel()
    tol = ctypes.c_double(0.0)
    stop = ctypes.c_int64(0)
    code = {None: 0, "semi": 1, "strict": 2}[definite]
    bad_p = ctypes.cast(bad.data_ptr(), ctypes.POINTER(ctypes.c_uint8))
    rc = lib.gtn_check_symmetric(flat.shape[0], flat.shape[-1], _ptr(flat), start, chunk, rtol, code, bad_p, tol, stop)
    if rc < 0:
        raise RuntimeError(f"gtn_torch: the native check supports k <= {MAX_DIM}, got {flat.shape[-1]}")
    if rc == 1:
        return "asym", tol.value, None
    if rc == 2:
        return "chol", tol.value, int(stop.value)
    return "ok", None, None


def spd_inverse(M: torch.Tensor) -> tuple[torch.Tensor, int | None]:
    """Inverses of SPD CPU float64 ``M (nmat, k, k)`` by Cholesky (lower triangle read), vectorised across
    matrices. Returns ``(inverses (nmat, k, k), None)``, or ``(None, index)`` of a matrix that is not PD."""
    lib = kernel()
    M = M.detach().contiguous()
    out = torch.empty_like(M)
    bad = ctypes.c_int64(-1)
    rc = lib.gtn_spd_inverse(M.shape[0], M.shape[-1], _ptr(M), _ptr(out), bad)
    if rc < 0:
        raise RuntimeError(f"gtn_torch: the native inverse supports k <= {MAX_DIM}, got {M.shape[-1]}")
    return (out, None) if rc == 0 else (None, int(bad.value))
