"""Partial evaluation of a small JAX function on its constants, one scalar at a time.

`scalarise(f)` traces f (unbatched) to a jaxpr, then re-evaluates that jaxpr with every array
held as a NumPy object array of scalars: an element is either a NumPy constant or a 0-d JAX
value. Whatever depends only on constants (for MJX: the model's indices, axes, offsets,
masses) is computed here, once, at trace time; data movement with constant indices (slice,
gather, scatter, concatenate, transpose, ...) becomes Python bookkeeping; multiplications by
0 or 1 and additions of 0 drop out. What is left is a graph of scalar arithmetic, which under
`vmap` is a few elementwise loops over the batch that XLA fuses, instead of MJX's hundreds of
small gathers, transposes and 3x3 dots per state.

Only for small functions (all arrays a few hundred elements at most): the program grows with
the number of scalars. The result is the same function (the operations and their order are
kept, so it agrees with f to rounding); `tests/test_sim_batch.py` holds the MJX terms to it.
Primitives without a rule here are evaluated as they are on materialised arrays.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

# elementwise primitives: constants are folded with NumPy where NumPy rounds as XLA does
_NUMPY = {
    "add": np.add, "sub": np.subtract, "mul": np.multiply, "div": np.divide, "neg": np.negative,
    "max": np.maximum, "min": np.minimum, "lt": np.less, "le": np.less_equal, "gt": np.greater,
    "ge": np.greater_equal, "eq": np.equal, "ne": np.not_equal, "and": np.logical_and,
    "or": np.logical_or, "not": np.logical_not, "abs": np.abs, "sign": np.sign, "sqrt": np.sqrt,
}
_ELEMENTWISE = set(_NUMPY) | {
    "select_n", "convert_element_type", "sin", "cos", "tan", "exp", "log", "log1p", "expm1", "tanh",
    "atan2", "asin", "acos", "atan", "rsqrt", "integer_pow", "pow", "square", "rem", "floor", "ceil",
    "round", "is_finite", "nextafter", "erf", "logistic", "clamp", "copy", "copy_p", "stop_gradient",
    "sinh", "cosh", "exp2", "cbrt", "xor", "reduce_precision", "real", "imag",
}
# pure data movement of one operand (plus constant index operands)
_MOVE = {"slice", "squeeze", "broadcast_in_dim", "reshape", "transpose", "rev", "expand_dims",
         "dynamic_slice", "gather"}


def _is_const(x) -> bool:
    return isinstance(x, (np.generic, np.ndarray, int, float, bool))


def _concrete(prim, args, params):
    with jax.ensure_compile_time_eval():
        out = prim.bind(*[np.asarray(a) for a in args], **params)
    return [np.asarray(o) for o in out] if prim.multiple_results else [np.asarray(out)]


def _objarray(a):
    """NumPy array -> object array of NumPy scalars (shape kept)."""
    a = np.asarray(a)
    out = np.empty(a.shape, object)
    for i in np.ndindex(a.shape):
        out[i] = a[i]
    return out


def _from_jax(x):
    x = jnp.asarray(x)
    out = np.empty(x.shape, object)
    for i in np.ndindex(x.shape):
        out[i] = x[i]
    return out


def _to_jax(obj, dtype):
    if obj.shape == ():
        e = obj[()]
        return jnp.asarray(e, dtype)
    flat = [jnp.asarray(e, dtype) for e in obj.reshape(-1)]
    return jnp.stack(flat).reshape(obj.shape)


def _all_const(vals) -> bool:
    return all(_is_const(e) for v in vals for e in v.reshape(-1))


def _is(x, c) -> bool:
    return _is_const(x) and np.ndim(x) == 0 and x == c


def _scalar(name, prim, params, args, dtypes, out_dtype):
    if all(_is_const(a) for a in args):
        if name in _NUMPY:
            with np.errstate(all="ignore"):
                r = _NUMPY[name](*[np.asarray(a, d) for a, d in zip(args, dtypes)])
            return np.asarray(r).astype(out_dtype)[()]
        if name == "convert_element_type":
            return np.asarray(args[0]).astype(out_dtype)[()]
        if name == "select_n":
            return np.asarray(args[1 + int(args[0])], out_dtype)[()]
        return _concrete(prim, [np.asarray(a, d) for a, d in zip(args, dtypes)], params)[0][()]
    if name == "mul":
        a, b = args
        if _is(a, 0) or _is(b, 0):
            return np.zeros((), out_dtype)[()]
        if _is(a, 1):
            return b
        if _is(b, 1):
            return a
    elif name == "add":
        a, b = args
        if _is(a, 0):
            return b
        if _is(b, 0):
            return a
    elif name == "sub":
        a, b = args
        if _is(b, 0):
            return a
        if _is(a, 0):
            return -b
    elif name == "select_n":
        p, cases = args[0], args[1:]
        if _is_const(p):
            return cases[int(p)]
        if all(c is cases[0] for c in cases):
            return cases[0]
    elif name in ("convert_element_type", "copy", "copy_p") and not _is_const(args[0]):
        if args[0].dtype == out_dtype:
            return args[0]
    elif name == "and":
        if any(_is(a, False) for a in args):
            return np.bool_(False)
    elif name == "or":
        if any(_is(a, True) for a in args):
            return np.bool_(True)
    return prim.bind(*[jnp.asarray(a, d) if _is_const(a) else a for a, d in zip(args, dtypes)], **params)


def _elementwise(eqn, ins):
    name, shape = eqn.primitive.name, eqn.outvars[0].aval.shape
    dtypes = [v.aval.dtype for v in eqn.invars]
    ins = [np.broadcast_to(a, shape) for a in ins]
    out = np.empty(shape, object)
    for i in np.ndindex(shape):
        out[i] = _scalar(name, eqn.primitive, eqn.params, [a[i] for a in ins], dtypes, eqn.outvars[0].aval.dtype)
    return [out]


def _np_gather(ids, idx, params):
    """XLA gather of an index array, in NumPy (-1 where FILL_OR_DROP fills)."""
    dn = params["dimension_numbers"]
    if getattr(dn, "operand_batching_dims", ()):
        return None
    sizes, mode = tuple(params["slice_sizes"]), params["mode"]
    fill = "FILL" in str(mode).upper()
    idx = np.asarray(idx)
    bshape = idx.shape[:-1]
    keep = [d for d in range(ids.ndim) if d not in dn.collapsed_slice_dims]
    hi = np.array(ids.shape) - np.array(sizes)
    slices = []
    for b in np.ndindex(bshape):
        start = np.zeros(ids.ndim, np.int64)
        for k, d in enumerate(dn.start_index_map):
            start[d] = idx[b + (k,)]
        oob = bool(np.any(start < 0) or np.any(start > hi))
        start = np.clip(start, 0, hi)
        sl = ids[tuple(slice(a, a + n) for a, n in zip(start, sizes))].reshape([sizes[d] for d in keep])
        slices.append(np.full_like(sl, -1) if (oob and fill) else sl)
    win = tuple(sizes[d] for d in keep)
    arr = np.stack(slices).reshape(bshape + win) if slices else np.zeros(bshape + win, np.int64)
    # output: offset_dims hold the window dims in order, the rest the batch dims in order
    rank = len(bshape) + len(win)
    batch_pos = [i for i in range(rank) if i not in dn.offset_dims]
    perm = [0] * rank
    for j, pos in enumerate(batch_pos):
        perm[pos] = j
    for j, pos in enumerate(dn.offset_dims):
        perm[pos] = len(bshape) + j
    return np.transpose(arr, perm)


def _np_move(name, ids, params, rest):
    """Where each output element of a data-movement primitive comes from (element numbers of
    its operand, -1 for a fill), in NumPy; None where there is no rule."""
    if name == "slice":
        st = params["strides"] or (1,) * ids.ndim
        return ids[tuple(slice(a, b, c) for a, b, c in zip(params["start_indices"], params["limit_indices"], st))]
    if name == "squeeze":
        return np.squeeze(ids, axis=tuple(params["dimensions"]))
    if name == "broadcast_in_dim":
        shape, bd = tuple(params["shape"]), tuple(params["broadcast_dimensions"])
        return np.broadcast_to(ids.reshape([ids.shape[bd.index(d)] if d in bd else 1 for d in range(len(shape))]), shape)
    if name == "reshape":
        if params.get("dimensions") not in (None, ()):
            return None
        return ids.reshape(tuple(params["new_sizes"]))
    if name == "transpose":
        return np.transpose(ids, tuple(params["permutation"]))
    if name == "rev":
        return np.flip(ids, axis=tuple(params["dimensions"]))
    if name == "dynamic_slice":
        sizes = tuple(params["slice_sizes"])
        start = [min(max(int(np.asarray(r).reshape(())), 0), n - k) for r, n, k in zip(rest, ids.shape, sizes)]
        return ids[tuple(slice(a, a + k) for a, k in zip(start, sizes))]
    if name == "gather":
        return _np_gather(ids, rest[0], params)
    return None


def _move(eqn, ins):
    """Data movement: apply the primitive to the operand's element numbers, then pick."""
    op, rest = ins[0], ins[1:]
    if not _all_const(rest):
        return None
    rest = [np.array(r.tolist(), dtype=v.aval.dtype).reshape(r.shape) for r, v in zip(rest, eqn.invars[1:])]
    ids = np.arange(op.size, dtype=np.int64).reshape(op.shape)
    idx = _np_move(eqn.primitive.name, ids, eqn.params, rest)
    if idx is None:
        return None
    dtype = eqn.outvars[0].aval.dtype
    fill = eqn.params.get("fill_value") if eqn.primitive.name == "gather" else None
    filler = np.asarray(np.nan if fill is None else fill).astype(dtype)[()] if np.issubdtype(dtype, np.inexact) else np.zeros((), dtype)[()]
    flat = np.append(op.reshape(-1), np.array([filler], object))
    return [flat[np.where(idx >= 0, idx, op.size)]]


def _concatenate(eqn, ins):
    axis = eqn.params["dimension"]
    return [np.concatenate(ins, axis=axis)]


def _pad(eqn, ins):
    op, val = ins
    n = op.size
    ids = np.arange(n, dtype=np.int64).reshape(op.shape)
    idx = _concrete(eqn.primitive, [ids, np.int64(n)], eqn.params)[0]
    flat = np.append(op.reshape(-1), val.reshape(-1)[:1])
    out = np.empty(idx.shape, object)
    for i in np.ndindex(idx.shape):
        out[i] = flat[idx[i]]
    return [out]


def _np_scatter_targets(op_shape, idx, upd_shape, params):
    """For each update element (C order), the flat operand element it lands on (-1: dropped)."""
    dn = params["dimension_numbers"]
    if getattr(dn, "operand_batching_dims", ()):
        return None
    clip = "CLIP" in str(params["mode"]).upper()
    idx = np.asarray(idx)
    win_dims = tuple(dn.update_window_dims)
    op_win = [d for d in range(len(op_shape)) if d not in dn.inserted_window_dims]
    scatter_dims = [d for d in range(len(upd_shape)) if d not in win_dims]
    wsize = [upd_shape[d] for d in win_dims]
    out = np.full(int(np.prod(upd_shape, dtype=np.int64)), -1, np.int64)
    for n, u in enumerate(np.ndindex(tuple(upd_shape))):
        vec = idx[tuple(u[d] for d in scatter_dims)] if scatter_dims else idx
        vec = np.atleast_1d(vec)
        start = np.zeros(len(op_shape), np.int64)
        for k, d in enumerate(dn.scatter_dims_to_operand_dims):
            start[d] = vec[k]
        full = np.zeros(len(op_shape), np.int64)
        for j, d in enumerate(op_win):
            full[d] = wsize[j]
        if clip:
            start = np.clip(start, 0, np.array(op_shape) - np.maximum(full, 1) * (full > 0) - 0)
        target = start.copy()
        for j, d in enumerate(win_dims):
            target[op_win[j]] += u[d]
        if np.all(target >= 0) and np.all(target < np.array(op_shape)):
            out[n] = np.ravel_multi_index(tuple(target), tuple(op_shape))
    return out


def scatter_by(eqn, ins, add: bool, constant, add_scalar):
    """scatter(-add) with constant indices element by element: None when an index is not
    constant(e); add_scalar(a, b, dtype) adds two elements (this module's evaluation, or the
    native walk's generator, hpcjax.sim.codegen)."""
    op, indices, upd = ins
    if not all(constant(e) for e in indices.reshape(-1)):
        return None
    indices = np.array(indices.tolist(), dtype=eqn.invars[1].aval.dtype).reshape(indices.shape)
    targets = _np_scatter_targets(op.shape, indices, upd.shape, eqn.params)
    if targets is None:
        return None
    out = op.reshape(-1).copy()
    uflat = upd.reshape(-1)
    dtype = eqn.outvars[0].aval.dtype
    for k, t in enumerate(targets):
        if t >= 0:
            out[t] = add_scalar(out[t], uflat[k], dtype) if add else uflat[k]
    return [out.reshape(op.shape)]


def _dot_operands(eqn, lhs, rhs):
    """dot_general's operands as (batch, free, contracted) arrays: (l (nb, nl, nc), r (nb, nr, nc),
    the output's shape)."""
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    lf = [i for i in range(lhs.ndim) if i not in lc and i not in lb]
    rf = [i for i in range(rhs.ndim) if i not in rc and i not in rb]
    l = np.transpose(lhs, (*lb, *lf, *lc))
    r = np.transpose(rhs, (*rb, *rf, *rc))
    bs = l.shape[: len(lb)]
    lfs, rfs = l.shape[len(lb): len(lb) + len(lf)], r.shape[len(rb): len(rb) + len(rf)]
    nb, nl, nr, nc = math.prod(bs), math.prod(lfs), math.prod(rfs), math.prod(l.shape[len(lb) + len(lf):])
    return l.reshape(nb, nl, nc), r.reshape(nb, nr, nc), bs + lfs + rfs


def dot_by(eqn, ins, scalar):
    """dot_general as a sum over the contracted index in order, from zero; scalar(op, a, b, dtypes,
    out_dtype) multiplies or adds two elements (this module's evaluation, or the native walk's
    generator, hpcjax.sim.codegen)."""
    l, r, shape = _dot_operands(eqn, *ins)
    (nb, nl, nc), nr = l.shape, r.shape[1]
    dl, dr = eqn.invars[0].aval.dtype, eqn.invars[1].aval.dtype
    dt = eqn.outvars[0].aval.dtype
    out = np.empty((nb, nl, nr), object)
    for b in range(nb):
        for i in range(nl):
            for j in range(nr):
                s = np.zeros((), dt)[()]
                for c in range(nc):
                    m = scalar("mul", l[b, i, c], r[b, j, c], [dl, dr], dt)
                    s = scalar("add", s, m, [dt, dt], dt)
                out[b, i, j] = s
    return [out.reshape(shape)]


_PRIMS = {"add": lax.add_p, "mul": lax.mul_p, "max": lax.max_p, "min": lax.min_p}


def _pair(op, a, b, dtypes, out):
    return _scalar(op, _PRIMS[op], {}, [a, b], dtypes, out)


def _add(a, b, dt):
    return _pair("add", a, b, [dt, dt], dt)


def reduce_by(eqn, ins, op, scalar):
    """reduce_<op> over its axes, element by element in order; scalar as dot_by's."""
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
            s = scalar(op, s, e, [dt, dt], dt)
        out[i] = s
    return [out]


def _cumsum(eqn, ins):
    (x,) = ins
    axis, reverse = eqn.params["axis"], eqn.params["reverse"]
    dt = eqn.outvars[0].aval.dtype
    xm = np.moveaxis(x, axis, -1)
    out = np.empty(xm.shape, object)
    n = xm.shape[-1]
    order = range(n - 1, -1, -1) if reverse else range(n)
    for i in np.ndindex(xm.shape[:-1]):
        s = None
        for k in order:
            s = xm[i + (k,)] if s is None else _scalar("add", lax.add_p, {}, [s, xm[i + (k,)]], [dt, dt], dt)
            out[i + (k,)] = s
    return [np.moveaxis(out, -1, axis)]


def _fallback(eqn, ins):
    args = [_to_jax(a, v.aval.dtype) for a, v in zip(ins, eqn.invars)]
    outs = eqn.primitive.bind(*args, **eqn.params)
    outs = outs if eqn.primitive.multiple_results else [outs]
    return [_from_jax(o) for o in outs]


def _constant(eqn, ins):
    """An equation on constants only: NumPy where it rounds as XLA does, else XLA itself."""
    name, dt = eqn.primitive.name, eqn.outvars[0].aval.dtype
    arrs = [np.array(a.tolist(), v.aval.dtype).reshape(a.shape) for a, v in zip(ins, eqn.invars)]
    out = None
    with np.errstate(all="ignore"):
        if name in _NUMPY:
            out = _NUMPY[name](*arrs)
        elif name == "convert_element_type":
            out = arrs[0]
        elif name == "select_n":
            out = np.choose(arrs[0].astype(np.int64), arrs[1:]) if len(arrs) > 2 or arrs[0].ndim else arrs[1 + int(arrs[0])]
        elif name == "rem" and np.issubdtype(dt, np.integer):
            out = np.fmod(*arrs)
        elif name == "concatenate":
            out = np.concatenate(arrs, axis=eqn.params["dimension"])
        elif name == "iota":
            shape, dim = tuple(eqn.params["shape"]), eqn.params["dimension"]
            out = np.broadcast_to(np.arange(shape[dim]).reshape([-1 if i == dim else 1 for i in range(len(shape))]), shape)
        elif name in ("copy", "copy_p", "device_put") and len(arrs) == 1:
            out = arrs[0]
        elif name == "reduce_sum":
            out = np.sum(arrs[0], axis=tuple(eqn.params["axes"]))
        elif name == "reduce_max":
            out = np.max(arrs[0], axis=tuple(eqn.params["axes"]))
        elif name == "reduce_min":
            out = np.min(arrs[0], axis=tuple(eqn.params["axes"]))
        elif name == "cumsum":
            a, ax = arrs[0], eqn.params["axis"]
            out = np.flip(np.cumsum(np.flip(a, ax), axis=ax), ax) if eqn.params["reverse"] else np.cumsum(a, axis=ax)
        elif name in ("scatter", "scatter-add"):
            t = _np_scatter_targets(arrs[0].shape, arrs[1], arrs[2].shape, eqn.params)
            if t is not None:
                flat, u = arrs[0].reshape(-1).copy(), arrs[2].reshape(-1)
                for k, i in enumerate(t):
                    if i >= 0:
                        flat[i] = flat[i] + u[k] if name == "scatter-add" else u[k]
                out = flat.reshape(arrs[0].shape)
        elif name == "dot_general":
            out = dot_by(eqn, [_objarray(a) for a in arrs], _pair)[0]
            out = np.array(out.tolist(), dt).reshape(out.shape)
        elif name in _MOVE:
            flat = arrs[0].reshape(-1)
            idx = _np_move(name, np.arange(flat.size, dtype=np.int64).reshape(arrs[0].shape), eqn.params, arrs[1:])
            if idx is not None and not np.any(idx < 0):
                out = flat[idx]
    if out is None:
        return [_objarray(o) for o in _concrete(eqn.primitive, arrs, eqn.params)]
    return [_objarray(np.asarray(out).astype(dt))]


def _eval(jaxpr, consts, args):
    env = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _objarray(np.asarray(v.val, v.aval.dtype))
        return env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        outs = None
        if name in ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint"):
            cj = eqn.params.get("jaxpr", eqn.params.get("call_jaxpr"))
            if isinstance(cj, jcore.ClosedJaxpr):
                outs = _eval(cj.jaxpr, [_objarray(c) for c in cj.consts], ins)
            else:
                outs = _eval(cj, [], ins)
        elif name in ("custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr"):
            cj = eqn.params.get("call_jaxpr", eqn.params.get("fun_jaxpr"))
            outs = _eval(cj.jaxpr, [_objarray(c) for c in cj.consts], ins)
        elif _all_const(ins) and not eqn.effects:
            outs = _constant(eqn, ins)
        elif name in _ELEMENTWISE:
            outs = _elementwise(eqn, ins)
        elif name in _MOVE:
            outs = _move(eqn, ins)
        elif name == "pad":
            outs = _pad(eqn, ins)
        elif name == "concatenate":
            outs = _concatenate(eqn, ins)
        elif name == "scatter-add":
            outs = scatter_by(eqn, ins, True, _is_const, _add)
        elif name == "scatter":
            outs = scatter_by(eqn, ins, False, _is_const, _add)
        elif name == "dot_general":
            outs = dot_by(eqn, ins, _pair)
        elif name in ("reduce_sum", "reduce_max", "reduce_min"):
            outs = reduce_by(eqn, ins, {"reduce_sum": "add", "reduce_max": "max", "reduce_min": "min"}[name], _pair)
        elif name == "cumsum":
            outs = _cumsum(eqn, ins)
        if outs is None:
            outs = _fallback(eqn, ins)
        for v, x in zip(eqn.outvars, outs):
            env[v] = x
    return [read(v) for v in jaxpr.outvars]


def scalarise(f):
    """f (pytree of arrays -> pytree of arrays), rewritten scalar by scalar on its constants.
    Traces f again (make_jaxpr) each time the result is called; nothing is cached."""

    def g(*args):
        flat, tree = jax.tree.flatten(args)
        closed, out_shape = jax.make_jaxpr(lambda *xs: f(*jax.tree.unflatten(tree, xs)), return_shape=True)(
            *[jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)) for x in flat]
        )
        outs = _eval(closed.jaxpr, [_objarray(c) for c in closed.consts], [_from_jax(x) for x in flat])
        leaves = [_to_jax(o, s.dtype) for o, s in zip(outs, jax.tree.leaves(out_shape))]
        return jax.tree.unflatten(jax.tree.structure(out_shape), leaves)

    return g
