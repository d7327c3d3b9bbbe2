"""Training configuration from a JSON/TOML file: nested keys override TrialConfig fields
(`learn`, `sim` sub-tables for the learner and simulator); unknown keys are refused by name."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from hpcjax.train.trial import TrialConfig


def _apply(obj, overrides: dict, where: str):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for k, v in overrides.items():
        if k not in fields:
            raise ValueError(f"config: unknown key {where}{k!r}; valid: {', '.join(sorted(fields))}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            if not isinstance(v, dict):
                raise ValueError(f"config: {where}{k} must be a table")
            changes[k] = _apply(cur, v, f"{where}{k}.")
            continue
        shape = np.shape(cur)
        try:
            arr = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            if isinstance(cur, str) and isinstance(v, str):
                changes[k] = v
                continue
            raise ValueError(f"config: {where}{k} must be numeric, got {v!r}") from None
        if arr.shape != shape:
            raise ValueError(f"config: {where}{k} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"config: {where}{k} must be finite")
        if isinstance(cur, bool):
            changes[k] = bool(v)
        elif isinstance(cur, int) and not isinstance(cur, bool):
            if float(v) != math.floor(float(v)) or float(v) < 1:
                raise ValueError(f"config: {where}{k} must be a positive integer")
            changes[k] = int(v)
        elif shape:
            changes[k] = arr
        else:
            changes[k] = float(v)
    return obj.replace(**changes)


def load(path: str | Path | None, base: TrialConfig | None = None) -> TrialConfig:
    """The config file's keys over `base` (default TrialConfig(), protocol `authors`)."""
    base = base or TrialConfig()
    if path is None:
        return base
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file not found: {path}")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            import tomllib

            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except Exception as e:
        raise ValueError(f"{path}: malformed config ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the config must be a table of keys")
    return from_dict(data, base)


def from_dict(data: dict, base: TrialConfig | None = None) -> TrialConfig:
    return _apply(base or TrialConfig(), data, "")
