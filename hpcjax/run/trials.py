"""The trial layout: seeds x initial impedances (impedance sets, their files and rows), and the
`Trials` every group of a spec shares (trial t = hyper-parameter point x seed x impedance row,
outer to inner).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

IMPEDANCE_KEYS = ("file", "rows")


@dataclasses.dataclass
class ImpedanceSet:
    file: Path
    rows: list
    table: np.ndarray  # (len(rows), 12), the selected rows
    name: str = ""  # the file as the user named it (train and reproduce record this)


@dataclasses.dataclass
class Trials:
    """The trial layout shared by every group: trial t = (point[t], seeds[t], impedance row)."""

    point: np.ndarray
    seeds: np.ndarray
    impedance_set: np.ndarray
    rows: np.ndarray
    inits: np.ndarray
    hparams: dict  # key -> (T, *shape)
    files: list

    def __len__(self):
        return len(self.seeds)

    def keys(self):
        """The trials' PRNG keys, PRNGKey(seed) each."""
        import jax
        import jax.numpy as jnp

        return jax.vmap(jax.random.PRNGKey)(jnp.asarray(self.seeds))

    def select(self, sel) -> "Trials":
        return Trials(point=self.point[sel], seeds=self.seeds[sel], impedance_set=self.impedance_set[sel],
                      rows=self.rows[sel], inits=self.inits[sel], hparams={k: v[sel] for k, v in self.hparams.items()},
                      files=self.files)

    def extra(self, sel=slice(None)) -> dict:
        """What a sweep's records file holds beyond the trial layout (store.save_records)."""
        idx = np.arange(len(self))[sel]
        out = {"trial": idx, "point": self.point[sel], "impedance_set": self.impedance_set[sel],
               "impedance_file": np.array(self.files, dtype=str)[self.impedance_set[sel]]}
        out.update({f"hp_{k}": v[sel] for k, v in self.hparams.items()})
        return out


def batch(seeds, inits, rows=None) -> Trials:
    """Trials of seeds x initial impedances (seed-major) with no grid: the Python API's batch."""
    seeds = np.asarray(list(seeds), dtype=np.int64)
    inits = np.asarray(inits, dtype=np.float64)
    rows = np.arange(len(inits)) if rows is None else np.asarray(rows, dtype=np.int64)
    s, r = np.meshgrid(seeds, np.arange(len(inits)), indexing="ij")
    n = s.size
    return Trials(point=np.zeros(n, np.int64), seeds=s.ravel(), impedance_set=np.zeros(n, np.int64),
                  rows=rows[r.ravel()], inits=inits[r.ravel()], hparams={}, files=[""])


def seeds_from(v, what: str = "sweep: 'seeds'", seed0=None) -> list[int]:
    """A seed axis: a count N (with seed0, default 0: seeds seed0 .. seed0 + N - 1), a list of
    integers, or {first = F, count = N}."""
    if seed0 is not None and (isinstance(v, (list, dict))):
        raise ValueError(f"{what}: seed0 goes with a count of seeds (seeds = N), not with a list")
    if isinstance(v, int) and not isinstance(v, bool):
        s0 = 0 if seed0 is None else seed0
        if isinstance(s0, bool) or not isinstance(s0, int):
            raise ValueError(f"sweep: 'seed0' must be an integer, got {s0!r}")
        v = {"first": s0, "count": v}
    if isinstance(v, dict):
        unknown = sorted(set(v) - {"first", "count"})
        if unknown:
            raise ValueError(f"sweep: unknown key seeds.{unknown[0]}; valid: count, first")
        first, count = v.get("first", 0), v.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or isinstance(first, bool) or not isinstance(first, int):
            raise ValueError("sweep: seeds = {first = F, count = N} takes integers")
        if count < 1:
            raise ValueError(f"{what} is an empty axis (count < 1)")
        v = list(range(first, first + count))
    if v is None:
        raise ValueError(f"{what} is required (a list, or {{first = 0, count = N}})")
    if not isinstance(v, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        raise ValueError(f"{what} must be a list of integers, got {v!r}")
    if not v:
        raise ValueError(f"{what} is an empty axis")
    if len(set(v)) < len(v):
        raise ValueError(f"{what} repeats a seed")
    if any(s < 0 or s >= 2**32 for s in v):
        raise ValueError("seeds must lie in 0 .. 2**32 - 1")
    return list(v)


def pick_rows(rows, n: int) -> list[int]:
    """The rows of an n-row impedance file that `rows` selects: 'A:B', 'A,B,C', an int or a list."""
    from hpcjax import io

    if rows is None or isinstance(rows, str):
        return io.parse_rows(rows, n)
    if isinstance(rows, int) and not isinstance(rows, bool):
        return io.parse_rows(str(rows), n)
    if isinstance(rows, list) and all(isinstance(r, int) and not isinstance(r, bool) for r in rows):
        if not rows:
            raise ValueError("rows [] select no row (an empty axis)")
        bad = [r for r in rows if not 0 <= r < n]
        if bad:
            raise ValueError(f"rows {bad} out of range: the file has rows 0..{n - 1}")
        if len(set(rows)) < len(rows):
            dup = next(r for i, r in enumerate(rows) if r in rows[:i])
            raise ValueError(f"rows {rows}: row {dup} is listed twice (the same trials twice)")
        return list(rows)
    raise ValueError(f"rows must be 'A:B', 'A,B,C' or a list of integers, got {rows!r}")


def impedance_set(path: Path, rows, name: str = "") -> ImpedanceSet:
    """The selected rows of one impedance CSV."""
    from hpcjax import io

    table = io.read_impedance_csv(path)
    rows = pick_rows(rows, len(table))
    return ImpedanceSet(file=path, rows=rows, table=table[rows], name=name)


def impedance_sets(v, base_dir: Path) -> list[ImpedanceSet]:
    """A sweep's impedance axis: one {file, rows} table or a list of them, no row twice."""
    from hpcjax import io

    if v is None:
        raise ValueError("sweep: 'impedances' is required (a CSV path with rows, {file = ..., rows = ...} "
                         "or a list of them)")
    sets = v if isinstance(v, list) else [v]
    if not sets:
        raise ValueError("sweep: 'impedances' is an empty axis")
    out, seen = [], set()
    for i, s in enumerate(sets):
        where = f"impedances[{i}]"
        if not isinstance(s, dict):
            raise ValueError(f"sweep: {where} must be a table with file (and rows)")
        unknown = sorted(set(s) - set(IMPEDANCE_KEYS))
        if unknown:
            raise ValueError(f"sweep: unknown key {where}.{unknown[0]}; valid: {', '.join(IMPEDANCE_KEYS)}")
        if not isinstance(s.get("file"), str):
            raise ValueError(f"sweep: {where}.file is required (a CSV path, relative to the sweep file)")
        path = Path(s["file"]).expanduser()
        path = (path if path.is_absolute() else base_dir / path).resolve()
        table = io.read_impedance_csv(path)
        try:
            rows = pick_rows(s.get("rows"), len(table))
        except ValueError as e:
            raise ValueError(f"sweep: {where}.rows: {e} ({path})") from None
        imp = ImpedanceSet(file=path, rows=rows, table=table[rows])
        for r in imp.rows:
            if (path, r) in seen:
                raise ValueError(f"sweep: {where}.rows: row {r} of {path} is listed twice")
            seen.add((path, r))
        out.append(imp)
    return out


def rows_text(rows) -> str:
    """Rows as the paper's reports name them: '0–9' for a run of rows, else 'a, b, c'."""
    if rows == list(range(rows[0], rows[-1] + 1)) and len(rows) > 1:
        return f"{rows[0]}–{rows[-1]}"
    return ", ".join(map(str, rows))
