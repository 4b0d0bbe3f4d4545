"""The hand-vectorized native baseline: `native_sim.c` (beside this file), compiled at bench time
with the system C compiler and loaded with ctypes.

    build = native_sim.build()                 # NativeBuild, or NativeUnavailable(reason)
    state, status, metrics = native_sim.simulate(build, np.float32, *native_sim.pack(...), steps=...)

The C code does the bench's work (`workload.py`) with the wheel-contact check and all sixteen
metrics of `Metrics`, in float32 or float64; how it is laid out and why is in its own header
comment and in docs/performance.md ("The native baseline"). The compiled libraries go to a cache
directory (`$XDG_CACHE_HOME/twsbr-jax/native`, else `~/.cache/twsbr-jax/native`, else the
temporary directory), never into the repository; their names hash the source, the compiler and
the flags, so a changed source or compiler builds anew. Without a working compiler `build()`
returns a `NativeUnavailable` whose one-line reason the bench reports in place of the figures.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import numba_sim

# The same input arrays as the numba baseline's (`pack` turns the library's objects into them).
PARAM_FIELDS = numba_sim.PARAM_FIELDS
pack = numba_sim.pack

SOURCE = Path(__file__).with_name("native_sim.c")
N_METRICS = 16
DEFAULT_CHUNK = 256
MAX_CHUNK = 1024  # MAXCHUNK in the C source
# -O3 -march=native: the host's vector units. -fno-math-errno and -fno-trapping-math change no
# result (sqrt sets no errno; no floating-point trap is enabled) but let the compiler vectorize
# sqrt and turn the freeze's selects into blends; without -fno-trapping-math the main loop stays
# scalar (GCC 12: "control flow in loop"). -ffp-contract=fast: fused multiply-adds, the machine's
# fastest arithmetic (measured 1.1-1.2x faster than -ffp-contract=off), although JAX's rollout
# runs without them (twsbr_jax.configure caps XLA:CPU at AVX: docs/performance.md); float64
# results within 2.3e-15 of JAX's either way, and the "after settle" boundary is an integer step
# in both (a float k dt + dt, fused or not, could move it by a step). No -ffast-math: it
# would reassociate sums, and the float64 check is an operation-by-operation one.
FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-ffp-contract=fast", "-fPIC", "-shared")
# Used when the compiler accepts them (each is probed on an empty program first):
# -mprefer-vector-width=512: GCC uses 256-bit vectors by default even where the CPU has 512-bit
# ones; 512-bit ones measured 1.55x faster on the project's AVX-512 host, with bitwise the same
# results (x86 only). -fopenmp: threads over chunks.
WIDE_VECTORS_FLAG = "-mprefer-vector-width=512"
OPENMP_FLAG = "-fopenmp"
VARIANTS = {"float32": ("-DTWSBR_F32",), "float64": ()}


class NativeBuild(NamedTuple):
    """The two compiled variants and how they were made."""

    compiler: str  # path of the C compiler
    compiler_version: str  # its first --version line
    flags: tuple  # every flag of the compile, OpenMP's included when used
    openmp: bool  # threads over chunks (False: one thread, `note` says why)
    note: str  # "" or why OpenMP is off
    libraries: dict  # dtype name -> path of the shared library


class NativeUnavailable(NamedTuple):
    """No native baseline on this machine: `reason` is one line."""

    reason: str


def find_compiler() -> str | None:
    """$CC if set (None when it names nothing runnable), else cc, gcc or clang on the PATH."""
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def cache_dir() -> Path:
    """Where the compiled libraries go (created on demand; never inside the repository)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    for d in (Path(base) / "twsbr-jax" / "native", Path(tempfile.gettempdir()) / f"twsbr-jax-native-{os.getuid()}"):
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise OSError("no writable cache directory for the native baseline")


def _first_line(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    return lines[0] if lines else ""


def _compile(cc: str, flags: tuple, out: Path) -> str | None:
    """Compile SOURCE into `out` (written beside and renamed, so concurrent builds never see half
    a library); None on success, else the compiler's first error line."""
    fd, tmp = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        proc = subprocess.run([cc, *flags, str(SOURCE), "-o", tmp, "-lm"], capture_output=True, text=True)
        if proc.returncode != 0:
            err = [ln for ln in proc.stderr.splitlines() if "error" in ln.lower()] or proc.stderr.splitlines() or ["?"]
            return err[0].strip()
        os.replace(tmp, out)
        return None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _accepts(cc: str, flag: str, where: Path) -> str | None:
    """None if `cc` compiles and links an empty shared library with `flag`, else its first error line."""
    src = where / "probe.c"
    if not src.exists():
        src.write_text("int twsbr_probe(void) { return 0; }\n")
    fd, out = tempfile.mkstemp(suffix=".so", dir=where)
    os.close(fd)
    try:
        proc = subprocess.run([cc, "-fPIC", "-shared", "-Werror", flag, str(src), "-o", out], capture_output=True, text=True)
        return None if proc.returncode == 0 else (_first_line(proc.stderr) or f"exit status {proc.returncode}")
    finally:
        os.unlink(out)


def build(cc: str | None = None) -> NativeBuild | NativeUnavailable:
    """Compile (or find in the cache) both variants. OpenMP is used when the compiler accepts
    -fopenmp; otherwise one thread, with the reason in `note`."""
    cc = cc or find_compiler()
    if cc is None:
        why = f"$CC={os.environ['CC']!r} is not a runnable compiler" if os.environ.get("CC") else "no C compiler (cc, gcc, clang) on the PATH"
        return NativeUnavailable(f"native baseline skipped: {why}")
    try:
        version = _first_line(subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout)
        where = cache_dir()
    except (OSError, subprocess.SubprocessError) as e:
        return NativeUnavailable(f"native baseline skipped: {cc} --version failed ({e})")
    source = SOURCE.read_bytes()
    flags = FLAGS + ((WIDE_VECTORS_FLAG,) if _accepts(cc, WIDE_VECTORS_FLAG, where) is None else ())
    no_openmp = _accepts(cc, OPENMP_FLAG, where)
    flags += () if no_openmp else (OPENMP_FLAG,)
    libs = {}
    for name, extra in VARIANTS.items():
        key = hashlib.sha256(repr((source, cc, version, flags, extra)).encode()).hexdigest()[:16]
        path = where / f"native_sim_{name}_{key}.so"
        if not path.exists():
            error = _compile(cc, flags + extra, path)
            if error:
                return NativeUnavailable(f"native baseline skipped: {cc} could not compile {SOURCE.name}: {error}")
        libs[name] = path
    note = f"OpenMP off (one thread): {cc} {OPENMP_FLAG} failed: {no_openmp}" if no_openmp else ""
    return NativeBuild(cc, version, flags, not no_openmp, note, libs)


_LOADED: dict = {}


def _library(path: Path):
    """The ctypes library at `path`, loaded once, with the entry point's signature."""
    lib = _LOADED.get(path)
    if lib is None:
        lib = ctypes.CDLL(str(path))  # CDLL releases the GIL during the call
        real = ctypes.c_float if lib.twsbr_real_size() == 4 else ctypes.c_double
        ptr = ctypes.c_void_p
        lib.twsbr_simulate.restype = ctypes.c_int
        lib.twsbr_simulate.argtypes = [
            ptr, ctypes.c_int, ptr, ptr, ptr, real, real, ptr, ctypes.c_double, ctypes.c_int, ctypes.c_double,
            ctypes.c_double, ctypes.c_double, ctypes.c_int, ctypes.c_int, ptr, ptr, ptr,
        ]
        lib.twsbr_sincos.restype = None
        lib.twsbr_sincos.argtypes = [ptr, ctypes.c_int, ptr, ptr]
        _LOADED[path] = lib
    return lib


def usable_threads() -> int:
    from twsbr_jax.host import usable_cores

    return usable_cores()


def check_plants(plants) -> None:
    """The C code does not check the parameters (the JAX rollout swaps an invalid robot for the
    nominal one and reports it; the bench's robots are all valid): refuse invalid rows here."""
    pl = np.asarray(plants, np.float64)
    if pl.ndim != 2 or pl.shape[1] != len(PARAM_FIELDS):
        raise ValueError(f"plants must be (robots, {len(PARAM_FIELDS)}), got shape {pl.shape}")
    body, limit = pl[:, :-1], pl[:, -1]
    bad = ~(np.isfinite(body).all(1) & (body[:, [0, 1, 2, 3, 4, 10]] > 0).all(1) & (body >= 0).all(1)
            & ~np.isnan(limit) & (limit > 0))
    if bad.any():
        raise ValueError(f"native baseline: robot {int(np.flatnonzero(bad)[0])} has invalid parameters")


def simulate(nb: NativeBuild, dtype, plants, nom, gains, x0, amp, period, dist, dt, steps, fall_angle=1.0,
             settle_time=5.0, friction_coefficient=0.8, threads=None, chunk=DEFAULT_CHUNK):
    """Run robots in `dtype` (float32 or float64). plants (B, 13) Params fields in PARAM_FIELDS
    order; nom (14,) the nominal fields plus rho; gains (14,); x0 (8,); dist (8,) (`pack` makes
    them). Returns (final state (B, 8), status (B,) int32, metrics (B, 16) in `Metrics` order) in
    `dtype`. The reference and disturbance tables are computed inside the call."""
    name = np.dtype(dtype).name
    if name not in nb.libraries:
        raise ValueError(f"native baseline: dtype {name!r} is not float32 or float64")
    if not (isinstance(steps, (int, np.integer)) and steps > 0):
        raise ValueError(f"native baseline: steps must be a positive integer, got {steps!r}")
    if not (1 <= chunk <= MAX_CHUNK):
        raise ValueError(f"native baseline: chunk {chunk} outside [1, {MAX_CHUNK}]")
    if float(nom[13]) != 1.0:
        raise ValueError("native baseline: only nominal models with body reaction (rho = 1) are built")
    check_plants(plants)
    lib = _library(nb.libraries[name])
    dt_ = np.dtype(dtype)
    pl, nm, gn, x, di = (np.ascontiguousarray(a, dt_) for a in (plants, nom, gains, x0, dist))
    n = pl.shape[0]
    state = np.zeros((n, 8), dt_)
    status = np.zeros(n, np.int32)
    metrics = np.zeros((n, N_METRICS), dt_)
    threads = usable_threads() if threads is None else threads
    rc = lib.twsbr_simulate(
        pl.ctypes.data, n, nm.ctypes.data, gn.ctypes.data, x.ctypes.data, float(dt_.type(amp)), float(dt_.type(period)),
        di.ctypes.data, float(dt), int(steps), float(fall_angle), float(settle_time), float(friction_coefficient),
        int(threads), int(chunk), state.ctypes.data, status.ctypes.data, metrics.ctypes.data,
    )
    if rc != 0:
        raise RuntimeError(f"native baseline failed (code {rc}: -1 chunk, -2 out of memory, -3 no body reaction)")
    return state, status, metrics


def sincos(nb: NativeBuild, x):
    """(sin x, cos x) by the C loop's branch-free `sincos_r`, in x's dtype (float32 or float64)."""
    x = np.ascontiguousarray(x)
    s, c = np.empty_like(x), np.empty_like(x)
    _library(nb.libraries[x.dtype.name]).twsbr_sincos(x.ctypes.data, x.size, s.ctypes.data, c.ctypes.data)
    return s, c


def openmp_threads(nb: NativeBuild) -> int:
    """The threads the float64 library's OpenMP runtime would start by default (0: no OpenMP)."""
    return int(_library(nb.libraries["float64"]).twsbr_openmp_threads())
