"""A scan run as one native CPU kernel per call: the C++ of its step generated from the step's
jaxpr (`hpcjax.sim.codegen`), compiled on first use with the C++ compiler on PATH and called
through the XLA FFI, so that the whole walk is one kernel instead of ~54 XLA kernels per tick
whose intermediates go through memory.

The shared library is cached in `cache_dir()` (HPCJAX_KERNEL_CACHE, else
~/.cache/hpcjax/kernels) under a hash of the generated source, the compiler's version and
flags and the jaxlib version, so a second process loads it instead of compiling. The flags
keep IEEE order (-O2 -fno-fast-math -ffp-contract=off: no reassociation, no fused multiply-add)
and every operation is elementwise over a group of lanes, so a lane's bits do not depend on
its neighbours, its group, the thread or the batch size. The kernel's inputs are broadcast to
the batch (`vmap_method="broadcast_all"`); XLA does not partition a custom call, so on several
devices it runs inside a `shard_map` (as the engine's programs do).
"""
from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import jax
import numpy as np

from hpcjax.sim import kernel_source

FLAGS = ("-std=c++17", "-O2", "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off", "-fno-math-errno")
COMPILER_ENV = "HPCJAX_CXX"  # the compiler to use (default: g++ on PATH)
CACHE_ENV = "HPCJAX_KERNEL_CACHE"
THREADS_ENV = "HPCJAX_NATIVE_THREADS"  # lanes split over this many threads inside one call (default 1)
WIDTH_ENV = "HPCJAX_NATIVE_WIDTH"  # lanes per vector group (default 2; 1 is the scalar loop; the same bits)


class CompilerMissing(ValueError):
    """No C++ compiler for the native kernel: SimConfig(backend="native") cannot run here
    (a ValueError, so the commands report it in one line, as a bad setting)."""


def compiler_name() -> str:
    return os.environ.get(COMPILER_ENV, "g++")


def compiler() -> str | None:
    """The C++ compiler's path (HPCJAX_CXX, else g++ on PATH), or None."""
    return shutil.which(compiler_name())


def available() -> bool:
    return compiler() is not None


def cache_dir() -> Path:
    d = os.environ.get(CACHE_ENV)
    return Path(d) if d else Path.home() / ".cache" / "hpcjax" / "kernels"


@functools.lru_cache(maxsize=None)
def _compiler_version(cxx: str) -> str:
    p = subprocess.run([cxx, "--version"], capture_output=True, text=True)
    return p.stdout.splitlines()[0] if p.stdout else cxx


def _arch_flags() -> tuple[str, ...]:
    """-mavx2 where this CPU has AVX2 (4 doubles per instruction; without it GCC splits the
    lane vectors into SSE2 halves). No -mfma: IEEE operations round the same in any width."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    return ("-mavx2",) if " avx2" in flags else ()


def build(source: str) -> Path:
    """The shared library of `source`, compiled into the cache unless it is there."""
    cxx = compiler()
    if cxx is None:
        raise CompilerMissing(
            f"the native walk needs a C++17 compiler: no {os.environ.get(COMPILER_ENV, 'g++')!r} on PATH "
            f"(install g++, set {COMPILER_ENV}, or use SimConfig(backend='analytic'))")
    import jaxlib

    flags = FLAGS + _arch_flags()
    key = hashlib.sha256("\n".join([source, jaxlib.__version__, _compiler_version(cxx), " ".join(flags)]).encode()).hexdigest()[:24]
    out = cache_dir() / f"walk_{key}.so"
    if out.exists():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        src = Path(tmp) / "walk.cc"
        src.write_text(source)
        so = Path(tmp) / "walk.so"
        cmd = [cxx, *flags, "-I", jax.ffi.include_dir(), str(src), "-o", str(so)]
        p = subprocess.run(cmd, capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"compiling the native walk failed ({' '.join(cmd)}):\n{p.stderr[-4000:]}")
        os.replace(so, out)  # atomic: a concurrent process sees the whole library or none
    return out


_REGISTERED: dict[str, object] = {}


def _target(source: str, symbol: str) -> str:
    if symbol not in _REGISTERED:
        lib = ctypes.cdll.LoadLibrary(str(build(source)))
        jax.ffi.register_ffi_target(symbol, jax.ffi.pycapsule(getattr(lib, symbol)), platform="cpu")
        _REGISTERED[symbol] = lib  # keep the library loaded
    return symbol


def _positive(env: str, default: str, hi: int) -> int:
    v = os.environ.get(env, default)
    try:
        n = int(v)
    except ValueError:
        n = 0
    if not 1 <= n <= hi:
        raise ValueError(f"{env}={v!r}: expected an integer from 1 to {hi}")
    return n


def threads() -> int:
    """Threads one kernel call splits its lanes over (HPCJAX_NATIVE_THREADS, default 1)."""
    return _positive(THREADS_ENV, "1", 256)


def width() -> int:
    """Lanes per vector group (HPCJAX_NATIVE_WIDTH, default 2: measured fastest of 1, 2, 4 here, the
    libm calls per lane dominating at 4)."""
    return _positive(WIDTH_ENV, "2", 16)


def _sds(x):
    x = x if hasattr(x, "dtype") else np.asarray(x)
    return jax.ShapeDtypeStruct(np.shape(x), x.dtype)


def scan(step, consts, params, init, xs):
    """`lax.scan(lambda c, x: step(consts, params, c, x), init, xs)` as one native kernel per call.

    consts: a pytree compiled into the kernel (the model, the configuration; a leaf that is
    traced, a configuration field swept as a hyper-parameter, becomes a kernel input instead);
    params: a pytree of the kernel's inputs (traced or not: one kernel for every value). Returns (final carry, ys) like lax.scan. It vmaps
    (`vmap_method="broadcast_all"`: every input gets the batch dimensions) and jits."""
    if jax.default_backend() != "cpu":
        raise ValueError(f"SimConfig(backend='native') runs on the CPU only, JAX's default backend here is "
                         f"{jax.default_backend()!r}: use backend='analytic' (the closed form) on a GPU")
    k_leaves, ktree = jax.tree.flatten(consts)
    # a traced leaf of consts (a configuration field under jit or vmap: a hyper-parameter) is
    # one more kernel input; the concrete ones are compiled in
    moved = [i for i, x in enumerate(k_leaves) if isinstance(x, jax.core.Tracer)]
    fixed = [None if i in moved else np.asarray(x) for i, x in enumerate(k_leaves)]
    step_given = step

    def step(k, p, c, x):
        p, extra = p
        leaves = list(fixed)
        for i, v in zip(moved, extra):
            leaves[i] = v
        return step_given(jax.tree.unflatten(ktree, leaves), p, c, x)

    params = (params, [k_leaves[i] for i in moved])
    p_leaves, ptree = jax.tree.flatten(params)
    c_leaves, ctree = jax.tree.flatten(init)
    x_leaves, xtree = jax.tree.flatten(xs)
    ticks = {np.shape(x)[0] for x in x_leaves}
    if len(ticks) != 1:
        raise ValueError(f"native.scan: xs leaves have different leading lengths {sorted(ticks)}")
    (n,) = ticks
    ytree = []

    def flat_step(p, c, x):
        c1, y = step(None, jax.tree.unflatten(ptree, p), jax.tree.unflatten(ctree, c), jax.tree.unflatten(xtree, x))
        c1_leaves, c1tree = jax.tree.flatten(c1)
        if c1tree != ctree:
            raise ValueError(f"native.scan: the step's carry changes structure from {ctree} to {c1tree}")
        y_leaves, yt = jax.tree.flatten(y)
        ytree.append(yt)
        return c1_leaves + y_leaves

    p_avals = [_sds(x) for x in p_leaves]
    c_avals = [_sds(x) for x in c_leaves]
    x_avals = [jax.ShapeDtypeStruct(np.shape(x)[1:], _sds(x).dtype) for x in x_leaves]
    source, symbol, y_avals = _generate(flat_step, p_avals, c_avals, x_avals, n)
    name = _target(source, symbol)
    out_types = c_avals + [jax.ShapeDtypeStruct((n,) + a.shape, a.dtype) for a in y_avals]
    call = jax.ffi.ffi_call(name, out_types, vmap_method="broadcast_all")
    outs = call(*p_leaves, *c_leaves, *x_leaves, threads=np.int64(threads()))
    carry = jax.tree.unflatten(ctree, outs[: len(c_avals)])
    return carry, jax.tree.unflatten(ytree[-1], outs[len(c_avals):])


def _generate(flat_step, p_avals, c_avals, x_avals, ticks):
    """The C++ source, its handler's symbol (named by the source's hash) and ys' avals."""
    src, y_avals = kernel_source.scan_source(flat_step, p_avals, c_avals, x_avals, ticks, "HPCJAX_SYMBOL", width())
    symbol = "hpcjax_walk_" + hashlib.sha256(src.encode()).hexdigest()[:16]
    return src.replace("HPCJAX_SYMBOL", symbol), symbol, y_avals
