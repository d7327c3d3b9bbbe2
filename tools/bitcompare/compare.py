"""Compare every records file (*.npz) under two run folders array by array, bit for bit.

    python tools/bitcompare/compare.py OLD NEW [--ignore NAME ...]
prints one line per file and exits 1 if any array differs (NaNs at the same places count as equal).
--ignore names arrays left out, e.g. impedance_file (the CSV's absolute path differs between
two checkouts).
"""
import sys
from pathlib import Path

import numpy as np


def main(a: str, b: str, ignore=()) -> int:
    a, b = Path(a), Path(b)
    files = sorted(p.relative_to(a) for p in a.rglob("*.npz"))
    if not files:
        print(f"no .npz under {a}")
        return 1
    bad = 0
    for rel in files:
        if not (b / rel).is_file():
            print(f"MISSING {rel}")
            bad += 1
            continue
        with np.load(a / rel) as za, np.load(b / rel) as zb:
            ka, kb = set(za.files) - set(ignore), set(zb.files) - set(ignore)
            diff = [k for k in sorted(ka & kb)
                    if za[k].shape != zb[k].shape or za[k].dtype != zb[k].dtype
                    or not np.array_equal(za[k], zb[k], equal_nan=za[k].dtype.kind in "fc")]
            extra = sorted(ka ^ kb)
            ok = not diff and not extra
            bad += not ok
            print(f"{'same' if ok else 'DIFF'} {rel}: {len(ka & kb)} arrays" + (f"; differ: {diff}" if diff else "")
                  + (f"; only in one: {extra}" if extra else ""))
    print(f"{len(files) - bad} of {len(files)} records files bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    args = sys.argv[1:]
    ignore = [args[i + 1] for i, x in enumerate(args) if x == "--ignore"]
    sys.exit(main(args[0], args[1], ignore))
