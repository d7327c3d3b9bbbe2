"""C++ statements of a scan's step, generated from its jaxpr (the loop and the FFI handler
around them: hpcjax.sim.kernel_source).

`kernel_source.scan_source(step, params, carry, xs)` traces `step(params, carry, x) -> (carry, y)`
for one lane (unbatched); `Emitter` writes the C++ that does the same scalar operations in the
same order: every array is an object array of scalars (as in
`hpcjax.sim.scalarise`), data movement with constant indices is bookkeeping at generation
time, each arithmetic element becomes one C++ statement on W lanes side by side (GCC vector
types; every operation elementwise, libm per element, so a lane's bits do not depend on its
group). The one source of the physics stays the JAX functions. Statements that read only the
step's parameters are hoisted out of the loop, equal statements computed once, and a sin or cos
whose argument equals an earlier call's at run time reuses its result (`Emitter.libm_call`); all exact.

XLA does not compute a jaxpr exactly as written: its algebraic simplifier rewrites some
operations in ways that round differently (`Emitter.xla_rewrite` applies those rules as XLA
does), and on a CPU with FMA, LLVM fuses some products into the sums they feed. The code here
rounds each operation on its own (compiled with -ffp-contract=off), so it equals the XLA
program compiled without FMA bit for bit, and the default one to its fused multiply-adds.

Folded at generation time: operations on constants (NumPy, which rounds as XLA does for
these), x * 1, x + 0, x - 0, and x * 0 -> 0 (the zero tangents of forward mode; exact for
finite x, and a non-finite state is invalid whatever its last bits). Primitives without a
rule raise NotImplementedError naming them. `shadow_values` evaluates what the generated
code computes in NumPy, operation by operation: the tool that finds the first intermediate
where it and XLA part.
"""
from __future__ import annotations

import math

import jax
import numpy as np

from hpcjax.sim import scalarise

CTYPE = {np.dtype(np.float64): "double", np.dtype(np.int32): "int32_t", np.dtype(np.bool_): "bool",
          np.dtype(np.int64): "int64_t"}

# the lane types of the generated code: W lanes of double (D) and of 64-bit integers (L: the
# comparison masks, -1 / 0, which also hold booleans, and the int32 values)
VTYPE = {np.dtype(np.float64): "D", np.dtype(np.int32): "L", np.dtype(np.bool_): "L", np.dtype(np.int64): "L"}

_BINARY = {"add": "({a} + {b})", "add_any": "({a} + {b})", "sub": "({a} - {b})", "mul": "({a} * {b})",
           "div": "({a} / {b})", "lt": "({a} < {b})", "le": "({a} <= {b})", "gt": "({a} > {b})",
           "ge": "({a} >= {b})", "eq": "({a} == {b})", "ne": "({a} != {b})", "max": "hj_max({a}, {b})",
           "min": "hj_min({a}, {b})", "atan2": "hj_atan2({a}, {b})", "pow": "hj_pow({a}, {b})",
           "nextafter": "hj_nextafter({a}, {b})"}
_UNARY = {"neg": "(-{a})", "abs": "hj_abs({a})", "sign": "hj_sign({a})", "sqrt": "hj_sqrt({a})",
          "sin": "hj_sin({a})", "cos": "hj_cos({a})", "tan": "hj_tan({a})", "floor": "hj_floor({a})",
          "ceil": "hj_ceil({a})", "is_finite": "hj_isfinite({a})", "copy": "{a}", "copy_p": "{a}",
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

    __slots__ = ("name", "dtype", "inv", "op", "args", "val")

    def __init__(self, name: str, dtype, inv: bool, op: str = "", args: tuple = ()):
        self.name, self.dtype, self.inv = name, np.dtype(dtype), inv
        self.op, self.args = op, args  # how it was computed, for XLA's rewrites of what uses it
        self.val = None  # its value, where the emitter shadows the code with NumPy (a debugging aid)


def _pow2(c) -> bool:
    m, _ = math.frexp(abs(float(c)))
    return c != 0 and m == 0.5


class Folded(np.float64):
    """A float constant we computed by folding an operation (XLA folds it after simplifying,
    so to XLA's rewrites it is not a constant yet); `op`, `args`: how."""


def _def(x, op):
    """x's operands if x is a scalar computed by `op` (add, mul, div, sqrt), else None."""
    if isinstance(x, (Sym, Folded)) and getattr(x, "op", "") == op:
        return x.args
    return None


def _form(x) -> str:
    """x's expression with every subtraction of a parameter (a loop invariant) left out: two
    values of one form are equal where those parameters are zero."""
    if isinstance(x, Sym):
        if x.op == "sub" and isinstance(x.args[1], Sym) and x.args[1].inv:
            return _form(x.args[0])
        if x.op in ("add", "mul") and len(x.args) == 2:
            return f"({_form(x.args[0])} {x.op} {_form(x.args[1])})"
        return x.name
    return repr(x)


def literal(x, dtype) -> str:
    dtype = np.dtype(dtype)
    if dtype == np.bool_:
        return "true" if bool(x) else "false"
    if np.issubdtype(dtype, np.integer):
        return f"{CTYPE[dtype]}({int(x)})"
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


class Emitter:
    def __init__(self, shadow: bool = False):
        self.shadow = shadow
        self.rank0 = False  # the operation at hand is on scalars (XLA rewrites some of those further)
        self.hoisted: list[str] = []
        self.body: list[str] = []
        self.memo: dict = {}
        self.count = 0
        self.calls: dict = {}  # (libm function, the argument's form) -> (argument, result) of a call in the step

    def ref(self, x, dtype) -> str:
        """A value as an operand: a variable, or a constant hoisted into one (all lanes)."""
        if isinstance(x, Sym):
            return x.name
        dtype = np.dtype(dtype)
        lit = literal(-1 if (dtype == np.bool_ and bool(x)) else x, np.int64 if dtype == np.bool_ else dtype)
        return self.emit(f"hj_c<{VTYPE[dtype]}>({lit})", dtype, True).name

    def emit(self, expr: str, dtype, inv: bool, op: str = "", args: tuple = ()) -> Sym:
        key = (expr, np.dtype(dtype).str)
        if key in self.memo:
            return self.memo[key]
        name = f"v{self.count}"
        self.count += 1
        (self.hoisted if inv else self.body).append(f"const {VTYPE[np.dtype(dtype)]} {name} = {expr};")
        s = Sym(name, dtype, inv, op, args)
        self.memo[key] = s
        return s

    # ------------------------------------------------------------------ one scalar

    def scalar(self, name, params, args, dtypes, out):
        r = self._scalar(name, params, args, dtypes, out)
        if self.shadow and isinstance(r, Sym) and r.val is None:
            vals = [a.val if isinstance(a, Sym) else a for a in args]
            r.val = self.fold(name, params, vals, dtypes, np.dtype(out))
        return r

    def _scalar(self, name, params, args, dtypes, out):
        out = np.dtype(out)
        if np.issubdtype(out, np.floating) and name in ("add", "add_any", "sub", "mul", "div"):
            r = self.xla_rewrite("add" if name == "add_any" else name, args, out)
            if r is not None:
                return r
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
            op = "add" if name == "add_any" else name
            return self.emit(_BINARY[name].format(a=r[0], b=r[1]), out, inv, op, tuple(args))
        if name in ("sin", "cos") and not inv:
            return self.libm_call(name, args[0], r[0], out)
        if name in _UNARY:
            return self.emit(_UNARY[name].format(a=r[0]), out, inv, name, tuple(args))
        if name == "select_n":
            if len(r) == 3:
                expr = f"({r[0]} ? {r[2]} : {r[1]})"
            else:
                expr = r[-1]
                for k in range(len(r) - 2, 0, -1):  # case k where the predicate equals k - 1
                    expr = f"({r[0]} == {self.ref(np.int32(k - 1), np.int32)} ? {r[k]} : {expr})"
            return self.emit(expr, out, inv)
        if name in ("and", "or", "xor", "not"):  # booleans are -1 / 0 masks, so bitwise is logical
            if name == "not":
                return self.emit(f"(~{r[0]})", out, inv)
            op = {"and": "&", "or": "|", "xor": "^"}[name]
            return self.emit(f"({r[0]} {op} {r[1]})", out, inv)
        if name == "convert_element_type":
            src = np.dtype(dtypes[0])
            if out == np.bool_:
                return self.emit(f"({r[0]} != {self.ref(src.type(0), src)})", out, inv)
            if np.issubdtype(out, np.floating):
                if src == np.bool_:
                    return self.emit(f"__builtin_convertvector(-{r[0]}, D)", out, inv)
                return self.emit(f"__builtin_convertvector({r[0]}, D)", out, inv)
            if src == np.bool_:
                return self.emit(f"(-{r[0]})", out, inv)
            if np.issubdtype(src, np.floating):
                return self.emit(f"hj_f2i<{CTYPE[out]}>({r[0]})", out, inv)
            return self.emit(r[0], out, inv)  # int32 <-> int64: the lanes hold both
        if name == "rem":
            if np.issubdtype(out, np.integer):
                return self.emit(f"({r[0]} % {r[1]})", out, inv)
            return self.emit(f"hj_fmod({r[0]}, {r[1]})", out, inv)
        if name == "integer_pow":
            return self.integer_pow(args[0], params["y"], out)
        if name == "clamp":  # lax.clamp(lo, x, hi) = min(max(x, lo), hi)
            lo, x, hi = args
            m = self.scalar("max", {}, [x, lo], [dtypes[1], dtypes[0]], out)
            return self.scalar("min", {}, [m, hi], [out, dtypes[2]], out)
        if name == "square":
            return self.scalar("mul", {}, [args[0], args[0]], [dtypes[0]] * 2, out)
        raise NotImplementedError(f"codegen: no C++ rule for the elementwise primitive {name!r}")

    def libm_call(self, name, x, ref, out):
        """sin or cos of x in the step's loop. A call whose argument has the form of an earlier
        call's but for subtracted parameters (the foot's sin(hip - hip_frame), sin(hip - hip_frame
        + knee) against the contact's sin(hip), sin(hip + knee)) reuses that call's result in the
        lanes where the two arguments are equal bit for bit (the parameters are zero: level
        ground), and calls libm in the others: exact, and on level ground 4 of the tick's 11
        libm calls fewer."""
        key = (name, _form(x))
        earlier = self.calls.get(key)
        if earlier is not None and earlier[0] is not x:
            r = self.emit(f"hj_{name}_as({ref}, {earlier[0].name}, {earlier[1].name})", out, False, name, (x,))
        else:
            r = self.emit(_UNARY[name].format(a=ref), out, False, name, (x,))
        self.calls.setdefault(key, (x, r))
        return r

    def xla_rewrite(self, name, args, out):
        """The rewrites of XLA's algebraic simplifier that change rounding, applied as XLA
        applies them to the reference program (C: a literal constant of the program; A, B:
        anything else, a constant we folded included, which XLA folds only after
        simplifying): A - C -> A + (-C); C + A -> A + C, (A + C1) + C2 -> A + (C1 + C2),
        (C1 - A) + C2 -> (C1 + C2) - A, A * C + B * C -> (A + B) * C for C a power of 2;
        C * A -> A * C, (A * C1) * C2 -> A * (C1 * C2), on scalars also (A * C1) * (B * C2)
        -> (A * B) * (C1 * C2); A / C -> A * (1 / C), then (A / B) / (C / D) ->
        (A * D) / (B * C), (A / B) / C -> A / (B * C), A / (B / C) -> (A * C) / B.
        None: no rewrite applies."""
        a, b = args
        f = [out, out]
        lit = lambda x: _is_const(x) and not isinstance(x, Folded)
        var = lambda x: isinstance(x, (Sym, Folded))
        mul = lambda x, y: self.scalar("mul", {}, [x, y], f, out)
        add = lambda x, y: self.scalar("add", {}, [x, y], f, out)
        if name == "sub":
            if var(a) and lit(b):
                return add(a, self.fold("neg", {}, [b], [out], out))
            return None
        if name == "add":
            if lit(a) and var(b):
                return add(b, a)
            inner = _def(a, "add")
            if lit(b) and inner and var(inner[0]) and lit(inner[1]):
                return add(inner[0], self.fold("add", {}, [inner[1], b], f, out))
            inner = _def(a, "sub")
            if lit(b) and inner and lit(inner[0]) and var(inner[1]):
                return self.scalar("sub", {}, [self.fold("add", {}, [inner[0], b], f, out), inner[1]], f, out)
            pa, pb = _def(a, "mul"), _def(b, "mul")
            if pa and pb:
                for c in pa:
                    if lit(c) and _pow2(c) and any(x is c or (lit(x) and x == c) for x in pb):
                        other_a = pa[1] if pa[0] is c else pa[0]
                        other_b = pb[1] if (pb[0] is c or (lit(pb[0]) and pb[0] == c)) else pb[0]
                        return mul(add(other_a, other_b), c)
            return None
        if name == "mul":
            if _is(a, 1) or _is(b, 1) or _is(a, 0) or _is(b, 0):
                return None
            if lit(a) and var(b):
                a, b = b, a
            inner = _def(a, "mul")
            if lit(b) and inner and var(inner[0]) and lit(inner[1]):
                return mul(inner[0], self.fold("mul", {}, [inner[1], b], f, out))
            ib = _def(b, "mul")
            if self.rank0 and inner and ib and var(inner[0]) and lit(inner[1]) and var(ib[0]) and lit(ib[1]):
                return mul(mul(inner[0], ib[0]), self.fold("mul", {}, [inner[1], ib[1]], f, out))
            return None
        if name == "div":
            if var(a) and lit(b):
                return mul(a, self.fold("div", {}, [out.type(1), b], f, out))
            if var(a) or var(b):
                na, nb = _def(a, "div"), _def(b, "div")
                if na and nb:
                    return self.scalar("div", {}, [mul(na[0], nb[1]), mul(na[1], nb[0])], f, out)
                if na:
                    return self.scalar("div", {}, [na[0], mul(na[1], b)], f, out)
                if nb:
                    return self.scalar("div", {}, [mul(a, nb[1]), nb[0]], f, out)
                if _def(b, "sqrt"):
                    raise NotImplementedError("codegen: A / sqrt(B) (XLA rewrites it to A * rsqrt(B), not modelled)")
        return None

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
                e = Emitter()
                r = e.integer_pow(a[0][()], params["y"], out)
            elif name == "clamp":
                r = np.minimum(np.maximum(a[1], a[0]), a[2])
            elif name == "square":
                r = a[0] * a[0]
            else:
                raise NotImplementedError(f"codegen: no constant rule for the elementwise primitive {name!r}")
        r = np.asarray(r).astype(out)[()]
        if out == np.float64 and name in ("add", "add_any", "sub", "mul", "div", "neg", "sqrt"):
            r = Folded(r)
            r.op, r.args = ("add" if name == "add_any" else name), tuple(args)
        return r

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
            self.rank0 = shape == ()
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
        return scalarise.scatter_by(eqn, ins, add, _is_const, lambda a, b, dt: self._pair("add", a, b, [dt, dt], dt))

    def _pair(self, op, a, b, dtypes, out):
        return self.scalar(op, {}, [a, b], dtypes, out)

    def dot(self, eqn, ins):
        """dot_general as a sum over the contracted index in order, from zero (scalarise's rule)."""
        return scalarise.dot_by(eqn, ins, self._pair)

    def reduce(self, eqn, ins, op):
        return scalarise.reduce_by(eqn, ins, op, self._pair)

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


def shadow_values(fn, *args):
    """The outputs of `fn(*args)` (concrete arrays) as the generated code computes them, in
    NumPy: the same rewrites and folds, each operation rounded on its own."""
    closed = jax.make_jaxpr(fn)(*args)
    em = Emitter(shadow=True)
    ins = []
    for leaf in jax.tree.leaves(args):
        a = np.asarray(leaf)
        el = np.empty(a.shape, object)
        for k, idx in enumerate(np.ndindex(a.shape)):
            s = Sym(f"in{len(ins)}_{k}", a.dtype, False)
            s.val = a[idx]
            el[idx] = s
        ins.append(el)
    outs = em.jaxpr(closed, ins)
    return [np.array([e.val if isinstance(e, Sym) else e for e in o.reshape(-1)], v.aval.dtype).reshape(o.shape)
            for o, v in zip(outs, closed.jaxpr.outvars)]
