"""Small file helpers shared by the CLI, training and reports: atomic writes, impedance input."""
from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from hpcjax.control import fsic


def atomic_write_bytes(path, data: bytes) -> None:
    """Write to a temporary file beside `path`, fsync, then rename over it: a reader never
    sees a half-written file and a crash never destroys the previous version."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results should read like any file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=True) + "\n")


def sha256(*arrays) -> str:
    """One digest of arrays' dtypes, shapes and bytes (a trial layout, a grid, a checkpoint leaf)."""
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(memoryview(a.reshape(-1).view(np.uint8)) if a.size else b"")
    return h.hexdigest()


def did_you_mean(name, valid) -> str:
    """' (did you mean X?)' when a valid name is close to the unknown `name`, else ''."""
    import difflib

    close = difflib.get_close_matches(str(name), [str(v) for v in valid], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def flatten(table: dict, prefix: str = "") -> dict:
    """Nested tables as one level of dotted keys ({"a": {"b": 1}} -> {"a.b": 1}); an empty
    table has no keys."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(flatten(v, key) if isinstance(v, dict) else {key: v})
    return out


def differing_keys(a: dict, b: dict) -> list[str]:
    """The sorted keys whose JSON values differ between a and b (missing on one side counts)."""
    same = lambda k: json.dumps(a.get(k), sort_keys=True) == json.dumps(b.get(k), sort_keys=True)
    return sorted(k for k in set(a) | set(b) if not same(k))


def read_summary(folder, what: str = "run"):
    """A finished run's or sweep's summary.json; ValueError naming the folder if it is missing
    (the run has not finished) or malformed."""
    path = Path(folder) / "summary.json"
    if not path.is_file():
        raise ValueError(f"{folder}: no summary.json (is the {what} finished?)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: malformed ({e})") from None


def read_impedance_csv(path) -> np.ndarray:
    """(N, 12) impedances from a CSV with a header naming the 12 columns (an extra index
    column such as `row` is ignored)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"impedance file not found: {path}")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no impedance rows")
    missing = [c for c in fsic.COLUMNS if c not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing columns {', '.join(missing)}")
    try:
        a = np.array([[float(r[c]) for c in fsic.COLUMNS] for r in rows])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: non-numeric impedance value ({e})") from None
    return fsic.validate_impedance(a, name=str(path))


def parse_rows(spec: str | None, n: int) -> list[int]:
    """'A:B' (half-open), 'A' or 'A,B,C' -> row indices, checked against the file's n rows."""
    if spec is None or spec == "":
        return list(range(n))
    try:
        if ":" in spec:
            a, b = spec.split(":", 1)
            rows = list(range(int(a or 0), int(b) if b else n))
        else:
            rows = [int(x) for x in spec.split(",")]
    except ValueError:
        raise ValueError(f"rows {spec!r}: expected A:B, A or A,B,C") from None
    if not rows:
        raise ValueError(f"rows {spec!r} select no row")
    bad = [r for r in rows if r < 0 or r >= n]
    if bad:
        raise ValueError(f"rows {spec!r} out of range: the file has rows 0..{n - 1}")
    return rows


def parse_impedance(spec: str, row: int | None = None) -> np.ndarray:
    """'target', a CSV path (with `row`), or 12 comma-separated numbers."""
    if spec == "target":
        return fsic.TARGET.copy()
    if spec.endswith(".csv") or Path(spec).is_file():
        table = read_impedance_csv(spec)
        r = 0 if row is None else row
        if not 0 <= r < len(table):
            raise ValueError(f"--row {r} out of range: {spec} has rows 0..{len(table) - 1}")
        return table[r]
    try:
        vals = [float(x) for x in spec.split(",")]
    except ValueError:
        raise ValueError(f"impedance {spec!r}: expected 'target', a CSV file or 12 comma-separated numbers") from None
    return fsic.validate_impedance(vals)


def save_figure(fig, path, dpi: int = 120) -> None:
    """Render a matplotlib figure to PNG, close it, and write it atomically."""
    import io as _io

    import matplotlib.pyplot as plt

    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
