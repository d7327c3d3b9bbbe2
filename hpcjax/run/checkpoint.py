"""Atomic, verified, resumable checkpoints on top of orbax-checkpoint.

Layout (one directory per run, e.g. ``runs/NAME/checkpoints``)::

    checkpoints/
      120/                    a finalised step (orbax step directory)
        _CHECKPOINT_METADATA
        state/                the state pytree (orbax StandardSave, OCDBT/zarr)
        meta/metadata         JSON: fingerprint, per-leaf path/shape/dtype/sha256, digest
      130.orbax-checkpoint-tmp-<ts>/   a save in progress or killed mid-way: never restored
      corrupt/130-<ns>/       corrupt steps moved aside after a fallback restore (never deleted)

Atomicity comes from orbax: every save is written into ``<step>.orbax-checkpoint-tmp-<ts>``
and only when all items (state and meta) are complete is that directory renamed to ``<step>``
(one ``rename(2)``, atomic on a local/POSIX file system). Orbax only ever lists directories
without the tmp suffix as steps, so a process killed at any moment during a save (SIGKILL
included) leaves either the previous set of steps or the previous set plus the new complete one.
Old steps beyond ``keep`` are deleted only after the new step has been renamed into place.

On top of that every checkpoint carries a SHA-256 of each leaf's bytes, so restore detects
damage that orbax/tensorstore do not (a flipped byte in an array data file restores
silently with wrong values), and falls back to the previous good step.
"""
from __future__ import annotations

import hashlib
import json
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from hpcjax.io import flatten, sha256

__all__ = ["CheckpointError", "CorruptCheckpointWarning", "Checkpointer"]

_FORMAT = "hpcjax.checkpoint/1"
_STATE = "state"
_META = "meta"
_QUARANTINE = "corrupt"
_TMP_SUFFIX = ocp.path.step.TMP_DIR_SUFFIX  # ".orbax-checkpoint-tmp"


class CheckpointError(ValueError):
    """A checkpoint cannot be saved or restored; the message names the problem and the path."""


class CorruptCheckpointWarning(RuntimeWarning):
    """A checkpoint step was unreadable or failed verification and was skipped."""


# ----------------------------------------------------------------------------- helpers


def os_error(e: Exception, path) -> OSError | None:
    """The OSError inside tensorstore's write error (a full disk, a read-only file system: it
    raises ValueError with "[os_error_code='28']"), naming `path`; None if there is none. The
    save then reads "cannot write PATH: No space left on device" (the half-written step stays a
    tmp directory, never restored, removed by the next save)."""
    import errno as _errno
    import os
    import re

    m = re.search(r"os_error_code='?(\d+)", str(e))
    if m is None or int(m[1]) not in _errno.errorcode:
        return None
    code = int(m[1])
    return OSError(code, os.strerror(code), str(path))


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def _digest(meta: dict) -> str:
    body = {k: v for k, v in meta.items() if k != "digest"}
    return hashlib.sha256(_canonical(body).encode()).hexdigest()


def _key_name(k) -> str:
    if isinstance(k, jax.tree_util.DictKey):
        return str(k.key)
    if isinstance(k, jax.tree_util.GetAttrKey):
        return k.name
    if isinstance(k, jax.tree_util.SequenceKey):
        return str(k.idx)
    if isinstance(k, jax.tree_util.FlattenedIndexKey):
        return str(k.key)
    return str(k)


def _path(path) -> str:
    """'a/b/0' for dict key a, attribute b, index 0 (dicts and dataclasses name alike)."""
    return "/".join(_key_name(k) for k in path) or "<root>"


def _is_prng_key(x) -> bool:
    dt = getattr(x, "dtype", None)
    return dt is not None and jax.dtypes.issubdtype(dt, jax.dtypes.prng_key)


def _leaf_spec(x) -> tuple[list[int], str]:
    shape = [int(d) for d in np.shape(x)]
    dt = getattr(x, "dtype", None)
    dtype = str(dt) if dt is not None else str(np.asarray(x).dtype)
    return shape, dtype


def _host_all(leaves: list) -> list[np.ndarray]:
    """One device->host transfer for all leaves (typed PRNG keys as their uint32 key data).
    Arrays spanning several processes are gathered, so every process checksums the same bytes."""
    raw = [jax.random.key_data(x) if _is_prng_key(x) else x for x in leaves]
    if any(isinstance(x, jax.Array) and not x.is_fully_addressable for x in raw):
        from jax.experimental import multihost_utils

        raw = [multihost_utils.process_allgather(x, tiled=True)
               if isinstance(x, jax.Array) and not x.is_fully_addressable else x for x in raw]
    return [np.ascontiguousarray(np.asarray(a)) for a in jax.device_get(raw)]


def _abstract(x):
    """Restore target for one template leaf: keeps jax arrays jax (same sharding), numpy numpy."""
    if isinstance(x, jax.ShapeDtypeStruct):
        if getattr(x, "sharding", None) is None:
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=jax.sharding.SingleDeviceSharding(jax.devices()[0]))
        return x
    if isinstance(x, jax.Array):
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
    a = np.asarray(x)
    return jax.ShapeDtypeStruct(a.shape, a.dtype)


def _short(v: Any, n: int = 80) -> str:
    s = json.dumps(v, sort_keys=True, default=str)
    return s if len(s) <= n else s[: n - 3] + "..."


def _differences(a: dict, b: dict, name_a: str, name_b: str) -> list[str]:
    """Human-readable differences of two flat dicts, one per differing key."""
    out = []
    for k in sorted(set(a) | set(b)):
        if k not in b:
            out.append(f"{k}: only in {name_a} ({_short(a[k])})")
        elif k not in a:
            out.append(f"{k}: only in {name_b} ({_short(b[k])})")
        elif _canonical(a[k]) != _canonical(b[k]):
            out.append(f"{k}: {name_a}={_short(a[k])} {name_b}={_short(b[k])}")
    return out


def _fingerprint_diff(saved: dict, current: dict) -> list[str]:
    """One line per differing (dotted) key of two fingerprints."""
    return _differences(flatten(saved), flatten(current), "checkpoint", "current run")


def _diff_keys(diffs: list[str]) -> list[str]:
    return [d.split(":", 1)[0] for d in diffs]


def _first_line(e: Exception, n: int = 200) -> str:
    """An exception's message, short: its first line, without TensorStore's spec dump."""
    line = (str(e).strip().splitlines() or [""])[0].split(". See full TensorStore details")[0]
    return line if len(line) <= n else line[: n - 3] + "..."


def _orbax_noise(u) -> bool:
    """An unraisable exception of one of orbax's abandoned reads (see _drop_orbax_noise)."""
    e, code = u.exc_value, getattr(u.object, "cr_code", None)
    if code is not None and "orbax" in code.co_filename:
        return True
    return isinstance(e, RuntimeError) and "Event loop is closed" in str(e) and "orbax" in repr(u.object)


def _drop_orbax_noise() -> None:
    """When orbax fails to read one array of a damaged checkpoint it abandons its other
    in-flight reads; their coroutines are finalised later (at any later garbage collection, or
    at exit) and raise the same read error, "Event loop is closed" or GeneratorExit, which
    Python prints as dozens of "Exception ignored in <coroutine ...>" tracebacks. The failure
    itself is reported by restore (one warning line, or CheckpointError), so from the first
    failed read on, this process drops unraisable exceptions of orbax's coroutines (and only
    those)."""
    import sys

    hook = sys.unraisablehook
    if getattr(hook, "_hpcjax_drops_orbax_noise", False):
        return

    def filtered(u):
        if not _orbax_noise(u):
            hook(u)

    filtered._hpcjax_drops_orbax_noise = True
    sys.unraisablehook = filtered


# ----------------------------------------------------------------------------- checkpointer


class Checkpointer:
    """Keeps the last ``keep`` checkpoints of one run in ``directory``.

    ``fingerprint`` (JSON-serialisable dict: config, algorithm, batch shape, ...) is stored with
    each checkpoint; ``restore`` refuses (``CheckpointError``) to resume from checkpoints whose
    fingerprint differs and ``save`` refuses to write next to them, so they are never deleted.
    One writer per directory (the processes of one jax.distributed job saving global arrays
    together count as one: orbax coordinates them); any number of readers.
    """

    def __init__(self, directory, *, fingerprint: dict, keep: int = 3):
        if not isinstance(fingerprint, dict):
            raise CheckpointError(f"fingerprint must be a dict, got {type(fingerprint).__name__} (directory {directory})")
        try:
            self.fingerprint = json.loads(_canonical(fingerprint))
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"fingerprint for {directory} is not JSON-serialisable: {e}") from None
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise CheckpointError(f"keep must be a positive int, got {keep!r} (directory {directory})")
        self.directory = Path(directory).expanduser().absolute()
        self.keep = keep
        self._checked_for_writing = False
        self._closed = False
        self._mgr = ocp.CheckpointManager(
            self.directory,
            item_names=(_STATE, _META),
            options=ocp.CheckpointManagerOptions(
                max_to_keep=keep,
                enable_async_checkpointing=False,
                create=True,
                # Not at construction: a reader opening the directory while the writer is
                # mid-save would delete the writer's in-flight tmp directory. Done in save().
                cleanup_tmp_directories=False,
            ),
        )

    # -- paths / meta -------------------------------------------------------------------

    def _step_dir(self, step: int) -> Path:
        return self.directory / str(step)

    def _read_meta(self, step: int) -> dict:
        """The step's meta item, verified; raises on any problem (caller treats as corrupt)."""
        meta = self._mgr.restore(step, args=ocp.args.Composite(**{_META: ocp.args.JsonRestore()}))[_META]
        if not isinstance(meta, dict):
            raise ValueError(f"meta item missing or not a JSON object ({type(meta).__name__})")
        if meta.get("format") != _FORMAT:
            raise ValueError(f"unknown format {meta.get('format')!r}")
        if meta.get("digest") != _digest(meta):
            raise ValueError("meta digest mismatch (meta file damaged)")
        if meta.get("step") != step:
            raise ValueError(f"meta says step {meta.get('step')!r}, directory says {step}")
        return meta

    def _scan(self) -> tuple[list[int], dict[int, dict], dict[int, str]]:
        """(steps ascending, {step: meta}, {step: why-unreadable})."""
        self._mgr.reload()
        steps = sorted(self._mgr.all_steps())
        metas: dict[int, dict] = {}
        bad: dict[int, str] = {}
        for s in steps:
            try:
                metas[s] = self._read_meta(s)
            except Exception as e:  # noqa: BLE001 - any failure to read means corrupt
                bad[s] = f"{type(e).__name__}: {str(e)[:300]}"
        return steps, metas, bad

    def _foreign_error(self, metas: dict[int, dict], what: str) -> CheckpointError | None:
        foreign = {s: _fingerprint_diff(m["fingerprint"], self.fingerprint) for s, m in metas.items()
                   if _canonical(m["fingerprint"]) != _canonical(self.fingerprint)}
        if not foreign:
            return None
        keys = sorted({k for d in foreign.values() for k in _diff_keys(d)})
        newest = max(foreign)
        lines = "".join(f"\n  {d}" for d in foreign[newest])
        return CheckpointError(
            f"{what}: checkpoint(s) at step(s) {sorted(foreign)} in {self.directory} were made with a different "
            f"fingerprint; differing keys: {', '.join(keys)}. Differences at step {newest}:{lines}\n"
            f"Use another checkpoint directory for this run, or move those checkpoints away; "
            f"nothing was deleted."
        )

    # -- public API ---------------------------------------------------------------------

    def latest_step(self) -> int | None:
        """Newest finalised step on disk (not verified), or None."""
        self._mgr.reload()
        return self._mgr.latest_step()

    def save(self, step: int, state) -> None:
        """Atomically write ``state`` (any pytree of jax/numpy arrays) as checkpoint ``step``."""
        if self._closed:
            raise CheckpointError(f"Checkpointer for {self.directory} is closed")
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
            raise CheckpointError(f"step must be a non-negative int, got {step!r} (directory {self.directory})")
        step = int(step)
        if not self._checked_for_writing:
            self._prepare_for_writing()
        self._mgr.reload()
        latest = self._mgr.latest_step()
        if latest is not None and step <= latest:
            raise CheckpointError(
                f"cannot save step {step} in {self.directory}: step {latest} already exists (steps must increase)"
            )
        leaves, _ = jax.tree_util.tree_flatten_with_path(state)
        if not leaves:
            raise CheckpointError(f"state for step {step} has no array leaves (directory {self.directory})")
        specs = []
        for (p, x), host in zip(leaves, _host_all([x for _, x in leaves])):
            shape, dtype = _leaf_spec(x)
            specs.append({"path": _path(p), "shape": shape, "dtype": dtype, "sha256": sha256(host)})
        meta = {"format": _FORMAT, "step": step, "fingerprint": self.fingerprint, "leaves": specs,
                "saved_at": time.time()}
        meta["digest"] = _digest(meta)
        import logging

        absl = logging.getLogger("absl")  # orbax's writer threads log their exception's traceback
        level = absl.level  # there, then it is raised here: one line ("cannot write ...") is enough
        absl.setLevel(logging.CRITICAL)
        try:
            ok = self._mgr.save(
                step,
                args=ocp.args.Composite(**{_STATE: ocp.args.StandardSave(state), _META: ocp.args.JsonSave(meta)}),
                force=True,  # our own check above; orbax would otherwise silently skip (return False)
            )
            if ok:
                self._mgr.wait_until_finished()
        except ocp.checkpoint_manager.StepAlreadyExistsError as e:
            raise CheckpointError(f"cannot save step {step} in {self.directory}: {e}") from e
        except OSError as e:  # a full disk: name the step it could not write
            if e.filename is not None:
                raise
            raise OSError(e.errno, e.strerror, str(self.directory / str(step))) from e
        except ValueError as e:
            err = os_error(e, self.directory / str(step))
            if err is None:
                raise
            raise err from e
        finally:
            absl.setLevel(level)
        if not ok:
            raise CheckpointError(f"orbax declined to save step {step} in {self.directory}")

    def _prepare_for_writing(self) -> None:
        """First save: refuse foreign checkpoints (keep=... would delete them); drop dead tmp dirs."""
        _, metas, _ = self._scan()
        err = self._foreign_error(metas, "refusing to save")
        if err is not None:
            raise err
        if self.directory.is_dir() and jax.process_index() == 0:  # one process tidies a shared directory
            for p in self.directory.iterdir():
                if _TMP_SUFFIX in p.name and p.is_dir() and not p.is_symlink():
                    # left by a save that was killed; never a restorable checkpoint
                    shutil.rmtree(p, ignore_errors=True)
        self._checked_for_writing = True

    def restore(self, template) -> tuple[int, object] | None:
        """(step, state) from the newest good checkpoint, restored into ``template``'s pytree type.

        None if there are no checkpoints. Corrupt steps are skipped; when an older good step is
        used they are moved to ``directory/corrupt/`` (so that training can continue saving),
        one ``CorruptCheckpointWarning`` line each. Raises
        ``CheckpointError`` on a fingerprint or structure mismatch, or if every step is corrupt.
        """
        if self._closed:
            raise CheckpointError(f"Checkpointer for {self.directory} is closed")
        steps, metas, bad = self._scan()
        if not steps:
            return None
        err = self._foreign_error(metas, "cannot resume")
        if err is not None:
            raise err

        t_leaves, _ = jax.tree_util.tree_flatten_with_path(template)
        t_spec = [(_path(p), *_leaf_spec(x)) for p, x in t_leaves]
        abstract = jax.tree.map(_abstract, template)

        skipped: list[int] = []
        for s in reversed(steps):
            if s in bad:
                skipped.append(s)
                continue
            meta = metas[s]
            saved_spec = [(d["path"], d["shape"], d["dtype"]) for d in meta["leaves"]]
            if saved_spec != [(p, list(sh), dt) for p, sh, dt in t_spec]:
                raise CheckpointError(self._structure_message(s, saved_spec, t_spec))
            try:
                restored = self._mgr.restore(
                    s, args=ocp.args.Composite(**{_STATE: ocp.args.StandardRestore(abstract)})
                )[_STATE]
                r_leaves = jax.tree_util.tree_leaves(restored)
                if len(r_leaves) != len(meta["leaves"]):
                    raise ValueError(f"restored {len(r_leaves)} leaves, expected {len(meta['leaves'])}")
                for x, d in zip(_host_all(r_leaves), meta["leaves"]):
                    if sha256(x) != d["sha256"]:
                        raise ValueError(f"checksum mismatch for leaf {d['path']!r} (array data damaged)")
            except Exception as e:  # noqa: BLE001 - unreadable/garbage data means corrupt
                _drop_orbax_noise()
                bad[s] = f"{type(e).__name__}: {_first_line(e)}"
                skipped.append(s)
                continue
            if skipped:
                self._quarantine(skipped, bad, s)
            return s, restored

        details = "; ".join(f"step {s}: {bad[s]}" for s in reversed(steps))
        raise CheckpointError(f"all {len(steps)} checkpoint(s) in {self.directory} are corrupt: {details}")

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._mgr.close()

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------

    def _quarantine(self, steps: list[int], why: dict, resumed: int) -> None:
        """Move corrupt steps newer than the restored one out of the way (never deleted): one
        warning line per step, naming it, why it is corrupt and where it went."""
        qdir = self.directory / _QUARANTINE
        for s in steps if jax.process_index() == 0 else ():  # one process moves shared files
            src = self._step_dir(s)
            if not src.exists():
                continue
            dst = qdir / f"{s}-{time.time_ns()}"
            try:
                qdir.mkdir(exist_ok=True)
                src.rename(dst)
                done = f"set aside as {dst}"
            except OSError as e:
                done = f"could not be set aside ({e.strerror or e})"
            warnings.warn(f"checkpoint {src} is corrupt ({why[s]}); {done}; resuming from step {resumed}",
                          CorruptCheckpointWarning, stacklevel=3)
        self._mgr.reload()

    def _structure_message(self, step: int, saved, current) -> str:
        diffs = _differences({p: [list(sh), dt] for p, sh, dt in saved}, {p: [list(sh), dt] for p, sh, dt in current},
                             "checkpoint (shape, dtype)", "template")
        if not diffs:
            diffs.append("same leaves in a different order")
        shown = "; ".join(diffs[:20]) + (f"; ... ({len(diffs) - 20} more)" if len(diffs) > 20 else "")
        return (f"checkpoint step {step} at {self._step_dir(step)} does not match the template's structure, "
                f"shapes or dtypes: {shown}")

