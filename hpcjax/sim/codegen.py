"""C++ of one lane of a scan, generated from the jaxpr of its step.

`scan_source(step, params, carry, xs)` traces `step(params, carry, x) -> (carry, y)` for one
lane (unbatched) and writes the C++ of a loop over the steps that does the same scalar
operations in the same order: every array is an object array of scalars (as in
`hpcjax.sim.scalarise`), data movement with constant indices is bookkeeping at generation
time, each arithmetic element becomes one C++ statement on `double` / `int32_t` / `bool`. So
the native walk rounds as the JAX program does, operation by operation (no reassociation,
no fused multiply-add: it is compiled with -ffp-contract=off), with the one source of the
physics still the JAX functions. Statements that read only the step's parameters are hoisted
out of the loop, equal statements computed once (both exact).

Folded at generation time: operations on constants (NumPy, which rounds as XLA does for
these), x * 1, x + 0, x - 0, and x * 0 -> 0 (the zero tangents of forward mode; exact for
finite x, and a non-finite state is invalid whatever its last bits). Primitives without a
rule raise NotImplementedError naming them.
"""
from __future__ import annotations

import math

import jax
import numpy as np

from hpcjax.sim import scalarise

_CTYPE = {np.dtype(np.float64): "double", np.dtype(np.int32): "int32_t", np.dtype(np.bool_): "bool",
          np.dtype(np.int64): "int64_t"}

_BINARY = {"add": "({a} + {b})", "add_any": "({a} + {b})", "sub": "({a} - {b})", "mul": "({a} * {b})",
           "div": "({a} / {b})", "lt": "({a} < {b})", "le": "({a} <= {b})", "gt": "({a} > {b})",
           "ge": "({a} >= {b})", "eq": "({a} == {b})", "ne": "({a} != {b})", "max": "hj_max({a}, {b})",
           "min": "hj_min({a}, {b})", "atan2": "std::atan2({a}, {b})", "pow": "std::pow({a}, {b})",
           "nextafter": "std::nextafter({a}, {b})"}
_UNARY = {"neg": "(-{a})", "abs": "std::fabs({a})", "sign": "hj_sign({a})", "sqrt": "std::sqrt({a})",
          "sin": "std::sin({a})", "cos": "std::cos({a})", "tan": "std::tan({a})", "floor": "std::floor({a})",
          "ceil": "std::ceil({a})", "is_finite": "std::isfinite({a})", "copy": "{a}", "copy_p": "{a}",
          "stop_gradient": "{a}"}
# NumPy's rounding of these equals XLA's on CPU (IEEE operations, or the libm XLA calls)
_FOLD = {"add": np.add, "add_any": np.add, "sub": np.subtract, "mul": np.multiply, "div": np.divide,
         "neg": np.negative, "max": np.maximum, "min": np.minimum, "lt": np.less, "le": np.less_equal,
         "gt": np.greater, "ge": np.greater_equal, "eq": np.equal, "ne": np.not_equal, "abs": np.abs,
         "sign": np.sign, "sqrt": np.sqrt, "sin": np.sin, "cos": np.cos, "tan": np.tan, "floor": np.floor,
         "ceil": np.ceil, "is_finite": np.isfinite, "atan2": np.arctan2, "copy": lambda a: a,
         "copy_p": lambda a: a, "stop_gradient": lambda a: a}
_INLINE = ("jit", "pjit", "closed_call", "core_call", "custom_jvp_call", "custom_vjp_call", "remat", "checkpoint")


class Sym:
    """A scalar held in a C++ variable; `inv`: it depends on the step's parameters only."""

    __slots__ = ("name", "dtype", "inv")

    def __init__(self, name: str, dtype, inv: bool):
        self.name, self.dtype, self.inv = name, np.dtype(dtype), inv


def literal(x, dtype) -> str:
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return "true" if bool(x) else "false"
    if np.issubdtype(dtype, np.integer):
        return f"{_CTYPE[dtype]}({int(x)})"
    v = float(x)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "(-INFINITY)"
    return v.hex()


def _is_const(x) -> bool:
    return not isinstance(x, Sym)


def _is(x, c) -> bool:
    return _is_const(x) and x == c


def _array(x):
    """x as an object array (a 0-d one for a bare element)."""
    if isinstance(x, np.ndarray):
        return x
    a = np.empty((), object)
    a[()] = x
    return a


class _Emitter:
    def __init__(self):
        self.hoisted: list[str] = []
        self.body: list[str] = []
        self.memo: dict = {}
        self.count = 0

    def ref(self, x, dtype) -> str:
        return x.name if isinstance(x, Sym) else literal(x, dtype)

    def emit(self, expr: str, dtype, inv: bool) -> Sym:
        key = (expr, np.dtype(dtype).str)
        if key in self.memo:
            return self.memo[key]
        name = f"v{self.count}"
        self.count += 1
        (self.hoisted if inv else self.body).append(f"const {_CTYPE[np.dtype(dtype)]} {name} = {expr};")
        s = Sym(name, dtype, inv)
        self.memo[key] = s
        return s

    # ------------------------------------------------------------------ one scalar

    def scalar(self, name, params, args, dtypes, out):
        out = np.dtype(out)
        if all(_is_const(a) for a in args):
            return self.fold(name, params, args, dtypes, out)
        if name == "mul":
            a, b = args
            if _is(a, 0) or _is(b, 0):
                return out.type(0)
            if _is(a, 1):
                return b
            if _is(b, 1):
                return a
        elif name in ("add", "add_any"):
            a, b = args
            if _is(a, 0):
                return b
            if _is(b, 0):
                return a
        elif name == "sub" and _is(args[1], 0):
            return args[0]
        elif name == "select_n":
            p, cases = args[0], args[1:]
            if _is_const(p):
                return cases[int(p)]
            if all(c is cases[0] for c in cases):
                return cases[0]
        elif name == "and" and any(_is(a, False) for a in args):
            return np.bool_(False)
        elif name == "or" and any(_is(a, True) for a in args):
            return np.bool_(True)
        elif name in ("convert_element_type", "copy", "copy_p") and args[0].dtype == out:
            return args[0]
        inv = all(a.inv for a in args if isinstance(a, Sym))
        r = [self.ref(a, d) for a, d in zip(args, dtypes)]
        if name in _BINARY:
            return self.emit(_BINARY[name].format(a=r[0], b=r[1]), out, inv)
        if name in _UNARY:
            return self.emit(_UNARY[name].format(a=r[0]), out, inv)
        if name == "select_n":
            if len(r) == 3:
                expr = f"({r[0]} ? {r[2]} : {r[1]})"
            else:
                expr = r[-1]
                for k in range(len(r) - 2, 0, -1):  # case k where the predicate equals k - 1
                    expr = f"({r[0]} == {k - 1} ? {r[k]} : {expr})"
            return self.emit(expr, out, inv)
        if name in ("and", "or", "xor", "not"):
            logical = np.dtype(dtypes[0]) == np.bool_
            if name == "not":
                return self.emit(f"(!{r[0]})" if logical else f"(~{r[0]})", out, inv)
            op = {"and": "&", "or": "|", "xor": "^"}[name]
            return self.emit(f"({r[0]} {op} {r[1]})", out, inv)
        if name == "convert_element_type":
            src = np.dtype(dtypes[0])
            if np.issubdtype(out, np.integer) and np.issubdtype(src, np.floating):
                return self.emit(f"hj_f2i<{_CTYPE[out]}>({r[0]})", out, inv)
            if out == np.bool_:
                return self.emit(f"({r[0]} != 0)", out, inv)
            return self.emit(f"static_cast<{_CTYPE[out]}>({r[0]})", out, inv)
        if name == "rem":
            if np.issubdtype(out, np.integer):
                return self.emit(f"({r[0]} % {r[1]})", out, inv)
            return self.emit(f"std::fmod({r[0]}, {r[1]})", out, inv)
        if name == "integer_pow":
            return self.integer_pow(args[0], params["y"], out)
        if name == "clamp":  # lax.clamp(lo, x, hi) = min(max(x, lo), hi)
            lo, x, hi = args
            m = self.scalar("max", {}, [x, lo], [dtypes[1], dtypes[0]], out)
            return self.scalar("min", {}, [m, hi], [out, dtypes[2]], out)
        if name == "square":
            return self.scalar("mul", {}, [args[0], args[0]], [dtypes[0]] * 2, out)
        raise NotImplementedError(f"codegen: no C++ rule for the elementwise primitive {name!r}")

    def integer_pow(self, x, y, out):
        """lax.integer_pow as JAX lowers it: y = 2, 3, -1 directly, others by squaring."""
        mul = lambda a, b: self.scalar("mul", {}, [a, b], [out, out], out)
        if y == 0:
            return out.type(1)
        if y == 1:
            return x
        if y == 2:
            return mul(x, x)
        if y == 3:
            return mul(mul(x, x), x)
        if y == -1:
            return self.scalar("div", {}, [out.type(1), x], [out, out], out)
        n, acc = abs(y), None
        while n > 0:
            if n & 1:
                acc = x if acc is None else mul(acc, x)
            n >>= 1
            if n > 0:
                x = mul(x, x)
        return self.scalar("div", {}, [out.type(1), acc], [out, out], out) if y < 0 else acc

    def fold(self, name, params, args, dtypes, out):
        a = [np.asarray(x, d) for x, d in zip(args, dtypes)]
        with np.errstate(all="ignore"):
            if name in _FOLD:
                r = _FOLD[name](*a)
            elif name == "select_n":
                r = a[1 + int(a[0])]
            elif name == "convert_element_type":
                r = a[0]
            elif name in ("and", "or", "xor"):
                r = {"and": np.bitwise_and, "or": np.bitwise_or, "xor": np.bitwise_xor}[name](a[0], a[1])
            elif name == "not":
                r = np.logical_not(a[0]) if a[0].dtype == np.bool_ else np.invert(a[0])
            elif name == "rem":
                r = np.fmod(a[0], a[1])
            elif name == "integer_pow":
                e = _Emitter()
                r = e.integer_pow(a[0][()], params["y"], out)
            elif name == "clamp":
                r = np.minimum(np.maximum(a[1], a[0]), a[2])
            elif name == "square":
                r = a[0] * a[0]
            else:
                raise NotImplementedError(f"codegen: no constant rule for the elementwise primitive {name!r}")
        return np.asarray(r).astype(out)[()]

    # ------------------------------------------------------------------ one equation

    def eqn(self, eqn, ins):
        name = eqn.primitive.name
        if name in _INLINE:
            sub = eqn.params.get("jaxpr") or eqn.params.get("call_jaxpr") or eqn.params.get("fun_jaxpr")
            if sub is None:
                raise NotImplementedError(f"codegen: {name!r} without a jaxpr to inline")
            return self.jaxpr(sub, ins)
        if name in _FOLD or name in scalarise._ELEMENTWISE or name in ("add_any", "integer_pow", "clamp"):
            shape = eqn.outvars[0].aval.shape
            dtypes = [v.aval.dtype for v in eqn.invars]
            bins = [np.broadcast_to(a, shape) for a in ins]
            out = np.empty(shape, object)
            for i in np.ndindex(shape):
                out[i] = self.scalar(name, eqn.params, [a[i] for a in bins], dtypes, eqn.outvars[0].aval.dtype)
            return [out]
        if name in scalarise._MOVE:
            r = scalarise._move(eqn, ins)
            if r is None:
                raise NotImplementedError(f"codegen: {name!r} with indices that depend on the state")
            return r
        if name == "concatenate":
            return [np.concatenate(ins, axis=eqn.params["dimension"])]
        if name == "stack":
            return [np.stack(ins, axis=eqn.params["axis"])]
        if name == "unstack":
            m = np.moveaxis(ins[0], eqn.params["axis"], 0)
            return [m[k, ...] for k in range(m.shape[0])]
        if name == "pad":
            return scalarise._pad(eqn, ins)
        if name in ("scatter", "scatter-add", "scatter_add"):
            r = self.scatter(eqn, ins, add=name != "scatter")
            if r is None:
                raise NotImplementedError(f"codegen: {name!r} with indices that depend on the state")
            return r
        if name == "dot_general":
            return self.dot(eqn, ins)
        if name in ("reduce_sum", "reduce_max", "reduce_min"):
            return self.reduce(eqn, ins, {"reduce_sum": "add", "reduce_max": "max", "reduce_min": "min"}[name])
        if name in ("iota",):
            return [scalarise._objarray(scalarise._concrete(eqn.primitive, [], eqn.params)[0])]
        raise NotImplementedError(f"codegen: no C++ rule for the primitive {name!r}")

    def scatter(self, eqn, ins, add):
        op, indices, upd = ins
        if not all(_is_const(e) for e in indices.reshape(-1)):
            return None
        indices = np.array(indices.tolist(), dtype=eqn.invars[1].aval.dtype).reshape(indices.shape)
        targets = scalarise._np_scatter_targets(op.shape, indices, upd.shape, eqn.params)
        if targets is None:
            return None
        out = op.reshape(-1).copy()
        flat = upd.reshape(-1)
        dt = eqn.outvars[0].aval.dtype
        for k, t in enumerate(targets):
            if t >= 0:
                out[t] = self.scalar("add", {}, [out[t], flat[k]], [dt, dt], dt) if add else flat[k]
        return [out.reshape(op.shape)]

    def dot(self, eqn, ins):
        """dot_general as a sum over the contracted index in order, from zero (scalarise's rule)."""
        lhs, rhs = ins
        (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
        lf = [i for i in range(lhs.ndim) if i not in lc and i not in lb]
        rf = [i for i in range(rhs.ndim) if i not in rc and i not in rb]
        l = np.transpose(lhs, (*lb, *lf, *lc))
        r = np.transpose(rhs, (*rb, *rf, *rc))
        bs = l.shape[: len(lb)]
        lfs, rfs = l.shape[len(lb): len(lb) + len(lf)], r.shape[len(rb): len(rb) + len(rf)]
        nb, nl, nr, nc = math.prod(bs), math.prod(lfs), math.prod(rfs), math.prod(l.shape[len(lb) + len(lf):])
        l, r = l.reshape(nb, nl, nc), r.reshape(nb, nr, nc)
        dl, dr, dt = eqn.invars[0].aval.dtype, eqn.invars[1].aval.dtype, eqn.outvars[0].aval.dtype
        out = np.empty((nb, nl, nr), object)
        for b in range(nb):
            for i in range(nl):
                for j in range(nr):
                    s = np.zeros((), dt)[()]
                    for c in range(nc):
                        m = self.scalar("mul", {}, [l[b, i, c], r[b, j, c]], [dl, dr], dt)
                        s = self.scalar("add", {}, [s, m], [dt, dt], dt)
                    out[b, i, j] = s
        return [out.reshape(bs + lfs + rfs)]

    def reduce(self, eqn, ins, op):
        (x,) = ins
        axes = tuple(eqn.params["axes"])
        keep = [i for i in range(x.ndim) if i not in axes]
        xt = np.transpose(x, keep + list(axes))
        oshape = xt.shape[: len(keep)]
        xt = xt.reshape(oshape + (-1,))
        dt = eqn.outvars[0].aval.dtype
        out = np.empty(oshape, object)
        for i in np.ndindex(oshape):
            vals = xt[i]
            s = vals[0]
            for e in vals[1:]:
                s = self.scalar(op, {}, [s, e], [dt, dt], dt)
            out[i] = s
        return [out]

    def jaxpr(self, closed, ins):
        jaxpr = closed.jaxpr if hasattr(closed, "jaxpr") else closed
        consts = closed.consts if hasattr(closed, "consts") else []
        env = {}

        def read(v):
            if isinstance(v, jax.extend.core.Literal):
                return scalarise._objarray(np.asarray(v.val, v.aval.dtype))
            return env[v]

        for v, c in zip(jaxpr.constvars, consts):
            env[v] = scalarise._objarray(np.asarray(c))
        for v, x in zip(jaxpr.invars, ins):
            env[v] = x
        for e in jaxpr.eqns:
            outs = [_array(o) for o in self.eqn(e, [read(v) for v in e.invars])]
            for v, o in zip(e.outvars, outs):
                env[v] = o
        return [read(v) for v in jaxpr.outvars]


def _size(aval) -> int:
    return int(math.prod(aval.shape))


def scan_source(step, params, carry, x, ticks: int, symbol: str):
    """C++ (an XLA FFI handler named `symbol`) of `lax.scan(lambda c, x: step(params, c, x), carry, xs)`
    for one lane, vectorised over lanes by a loop with each lane's arithmetic scalar.

    params, carry: lists of ShapeDtypeStructs (every one a kernel input); x: the
    ShapeDtypeStructs of one step's slice of xs (its inputs hold `ticks` of them). Returns
    (source, ys avals of one step). The handler's inputs: params, carry, xs; its outputs: the
    final carry, then ys (ticks, ...) each; every input and output has leading batch
    dimensions (any number, the same for all), so that `vmap_method="broadcast_all"` holds."""
    closed = jax.make_jaxpr(step)(params, carry, x)
    n_p, n_c = len(params), len(carry)
    em = _Emitter()
    ins, loads_p, loads_c = [], [], []
    for i, a in enumerate(params):
        el = np.empty(a.shape, object)
        ct = _CTYPE[np.dtype(a.dtype)]
        for k, idx in enumerate(np.ndindex(a.shape)):
            loads_p.append(f"const {ct} p{i}_{k} = P{i}[{k}];")
            el[idx] = Sym(f"p{i}_{k}", a.dtype, True)
        ins.append(el)
    for i, a in enumerate(carry):
        el = np.empty(a.shape, object)
        ct = _CTYPE[np.dtype(a.dtype)]
        for k, idx in enumerate(np.ndindex(a.shape)):
            loads_c.append(f"{ct} c{i}_{k} = C{i}[{k}];")
            el[idx] = Sym(f"c{i}_{k}", a.dtype, False)
        ins.append(el)
    loads_x = []
    for i, a in enumerate(x):
        el = np.empty(a.shape, object)
        ct = _CTYPE[np.dtype(a.dtype)]
        for k, idx in enumerate(np.ndindex(a.shape)):
            loads_x.append(f"const {ct} x{i}_{k} = X{i}[t * {_size(a)} + {k}];")
            el[idx] = Sym(f"x{i}_{k}", a.dtype, False)
        ins.append(el)
    # the step's inputs are (params, carry, x) as three lists
    flat_in = ins
    outs = em.jaxpr(closed, flat_in)
    out_avals = [v.aval for v in closed.jaxpr.outvars]
    new_c, ys = outs[:n_c], outs[n_c:]
    y_avals = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in out_avals[n_c:]]
    for a, b in zip(out_avals[:n_c], carry):
        if a.shape != b.shape or np.dtype(a.dtype) != np.dtype(b.dtype):
            raise ValueError(f"codegen: the step's carry changes from {b} to {a}")
    stores_y, updates, finals = [], [], []
    for i, (y, a) in enumerate(zip(ys, y_avals)):
        for k, e in enumerate(y.reshape(-1)):
            stores_y.append(f"Y{i}[t * {_size(a)} + {k}] = {em.ref(e, a.dtype)};")
    temps = []
    for i, (c, a) in enumerate(zip(new_c, carry)):
        ct = _CTYPE[np.dtype(a.dtype)]
        for k, e in enumerate(c.reshape(-1)):
            temps.append(f"const {ct} n{i}_{k} = {em.ref(e, a.dtype)};")
            updates.append(f"c{i}_{k} = n{i}_{k};")
            finals.append(f"F{i}[{k}] = c{i}_{k};")

    lanes = [_size(a) for a in params] + [_size(a) for a in carry] + [ticks * _size(a) for a in x]
    out_lanes = [_size(a) for a in carry] + [ticks * _size(a) for a in y_avals]
    in_types = [a.dtype for a in params] + [a.dtype for a in carry] + [a.dtype for a in x]
    out_types = [a.dtype for a in carry] + [a.dtype for a in y_avals]
    ptr = []
    names = [f"P{i}" for i in range(n_p)] + [f"C{i}" for i in range(n_c)] + [f"X{i}" for i in range(len(x))]
    for j, (nm, dt) in enumerate(zip(names, in_types)):
        ptr.append(f"const {_CTYPE[np.dtype(dt)]}* {nm} = static_cast<const {_CTYPE[np.dtype(dt)]}*>(ins[{j}]) + lane * {lanes[j]};")
    onames = [f"F{i}" for i in range(n_c)] + [f"Y{i}" for i in range(len(y_avals))]
    for j, (nm, dt) in enumerate(zip(onames, out_types)):
        ptr.append(f"{_CTYPE[np.dtype(dt)]}* {nm} = static_cast<{_CTYPE[np.dtype(dt)]}*>(outs[{j}]) + lane * {out_lanes[j]};")
    ind = "\n    "
    body = (
        f"static void walk_lane(int64_t lane, const void* const* ins, void* const* outs) {{{ind}"
        + ind.join(ptr + loads_p + em.hoisted + loads_c)
        + f"{ind}for (int64_t t = 0; t < {ticks}; ++t) {{{ind}    "
        + (ind + "    ").join(loads_x + em.body + stores_y + temps + updates)
        + f"{ind}}}{ind}" + ind.join(finals) + "\n}\n"
    )
    src = _TEMPLATE.format(
        n_in=len(lanes), n_out=len(out_lanes), lanes=", ".join(map(str, lanes)),
        out_lanes=", ".join(map(str, out_lanes)), body=body, symbol=symbol,
        in_bytes=", ".join(str(np.dtype(d).itemsize) for d in in_types),
        out_bytes=", ".join(str(np.dtype(d).itemsize) for d in out_types),
    )
    return src, y_avals


_TEMPLATE = r"""// Generated by hpcjax.sim.codegen from the jaxpr of one step: do not edit.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {{

// XLA's float max/min: NaN in either operand propagates
inline double hj_max(double a, double b) {{ return (a != a || a >= b) ? a : b; }}
inline double hj_min(double a, double b) {{ return (a != a || a <= b) ? a : b; }}
inline double hj_sign(double a) {{ return (a != a || a == 0.0) ? a : std::copysign(1.0, a); }}
inline int32_t hj_max(int32_t a, int32_t b) {{ return a >= b ? a : b; }}
inline int32_t hj_min(int32_t a, int32_t b) {{ return a <= b ? a : b; }}
inline int32_t hj_sign(int32_t a) {{ return (a > 0) - (a < 0); }}
// XLA's float -> integer conversion: NaN -> 0, saturating at the integer's range
template <typename I>
inline I hj_f2i(double a) {{
  if (a != a) return I(0);
  if (a <= static_cast<double>(std::numeric_limits<I>::min())) return std::numeric_limits<I>::min();
  if (a >= static_cast<double>(std::numeric_limits<I>::max())) return std::numeric_limits<I>::max();
  return static_cast<I>(a);
}}

constexpr int kIn = {n_in};
constexpr int kOut = {n_out};
constexpr int64_t kLane[kIn] = {{{lanes}}};
constexpr int64_t kOutLane[kOut] = {{{out_lanes}}};
constexpr int64_t kInBytes[kIn] = {{{in_bytes}}};
constexpr int64_t kOutBytes[kOut] = {{{out_bytes}}};

{body}
ffi::Error walk(int64_t threads, ffi::RemainingArgs args, ffi::RemainingRets rets) {{
  if (static_cast<int>(args.size()) != kIn || static_cast<int>(rets.size()) != kOut)
    return ffi::Error::InvalidArgument("hpcjax native walk: expected " + std::to_string(kIn) + " inputs and " +
                                       std::to_string(kOut) + " outputs");
  const void* ins[kIn];
  void* outs[kOut];
  int64_t lanes = -1;
  for (int i = 0; i < kIn; ++i) {{
    auto b = args.get<ffi::AnyBuffer>(i);
    if (b.has_error()) return b.error();
    const int64_t n = static_cast<int64_t>(b->size_bytes()) / kInBytes[i];
    if (lanes < 0) lanes = n / kLane[i];
    if (n != lanes * kLane[i])
      return ffi::Error::InvalidArgument("hpcjax native walk: input " + std::to_string(i) + " holds " +
                                         std::to_string(n) + " elements, not " + std::to_string(lanes) +
                                         " lanes of " + std::to_string(kLane[i]));
    ins[i] = b->untyped_data();
  }}
  for (int i = 0; i < kOut; ++i) {{
    auto r = rets.get<ffi::AnyBuffer>(i);
    if (r.has_error()) return r.error();
    const int64_t n = static_cast<int64_t>((*r)->size_bytes()) / kOutBytes[i];
    if (n != lanes * kOutLane[i])
      return ffi::Error::InvalidArgument("hpcjax native walk: output " + std::to_string(i) + " has the wrong size");
    outs[i] = (*r)->untyped_data();
  }}
  // lanes split into contiguous blocks, one per thread: a lane's arithmetic is the same
  // whichever thread runs it and whatever the batch
  const int64_t nt = threads < 1 ? 1 : (threads > lanes ? (lanes > 0 ? lanes : 1) : threads);
  auto run = [&](int64_t lo, int64_t hi) {{
    for (int64_t lane = lo; lane < hi; ++lane) walk_lane(lane, ins, outs);
  }};
  if (nt == 1) {{
    run(0, lanes);
  }} else {{
    std::vector<std::thread> pool;
    for (int64_t k = 1; k < nt; ++k) pool.emplace_back(run, lanes * k / nt, lanes * (k + 1) / nt);
    run(0, lanes / nt);
    for (auto& th : pool) th.join();
  }}
  return ffi::Error::Success();
}}

}}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL({symbol}, walk,
                              ffi::Ffi::Bind().Attr<int64_t>("threads").RemainingArgs().RemainingRets());
"""
