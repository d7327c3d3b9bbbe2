"""The performance page's measured tables, from the runs' own files: the cold `reproduce`
runs' reproduce.json (where the time goes: compiling, walking, the report),
benchmarks/rollout.py's JSON (evals/s with the engine's compile options and with XLA's) and
its JSON with both simulators (`--backends analytic,native`: the native walk against the closed
form and the peer, one run).

    python -m hpcjax.report.performance [--reproduce LABEL=RUN/reproduce.json ...] \\
        [--rollout LABEL=rollout.json ...] [--native LABEL=rollout.json ...] [--out docs/results] [--docs .]

merges the rows taken from those files into performance.json (a row per label: a label given
again replaces its row, the others stay, so a table can hold runs whose folders are gone) and
writes compile_table.md / rollout_table.md / native_table.md beside it from all its rows, then
refreshes the docs blocks that show them.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from hpcjax import io


def reproduce_row(label: str, r: dict) -> dict:
    """One cold reproduce run: wall, studies, compile (its groups' programs), walking, report."""
    studies = r["studies"].values()
    runs = [s["run"] for s in studies if not s.get("skipped")]
    compiled = [v for run in runs for v in run["compiled"].values()]
    prov = r.get("provenance", {})
    return {"label": label, "commit": prov.get("git_commit", "")[:7], "dirty": bool(prov.get("git_dirty")),
            "protocol": Path(r["protocol"]).name, "total_s": r["total_s"], "studies_s": r["studies_s"],
            "report_s": r["report_s"], "compile_s": sum(run["compile_s"] for run in runs),
            "programs": len(compiled), "from_cache": sum(bool(v["from_cache"]) for v in compiled),
            "walk_s": sum(run["run_s"] + run["eval_s"] for run in runs)}


def rollout_row(label: str, r: dict) -> dict:
    two = r.get("evals_per_s_2dev", {})
    mjx = r.get("mjx", {}).get("evals_per_s", {})
    return {"label": label, "options": r.get("compiler_options", {}), "cpu": r.get("cpu", ""),
            "evals_per_s": r["evals_per_s"], "evals_per_s_2dev": two, "mjx_evals_per_s": mjx,
            "peer_evals_per_s": r.get("peer_evals_per_s"), "ratio_vs_peer": r.get("ratio_vs_peer"),
            "mjx_vs_analytic": r.get("mjx_vs_analytic")}


def native_row(label: str, r: dict) -> dict:
    """One benchmark run with both simulators: each one's evals/s by batch on 1 and 2 host
    devices (the native walk also with its lanes on every core in one call), the peer, and the
    ratios of the best rates."""
    if "native" not in r or "analytic" not in r:
        raise SystemExit(f"{label}: not a run with both simulators (benchmarks/rollout.py --backends analytic,native)")
    a, n = r["analytic"], r["native"]
    best = lambda d: max([*d.get("evals_per_s", {}).values(), *d.get("evals_per_s_2dev", {}).values(),
                          *d.get("evals_per_s_threads", {}).values()])
    return {"label": label, "cpu": r.get("cpu", ""), "date": r.get("date", ""), "repeats": r.get("repeats"),
            "analytic": {k: a.get(k, {}) for k in ("evals_per_s", "evals_per_s_2dev", "compile_s")},
            "native": {k: n.get(k, {}) for k in ("evals_per_s", "evals_per_s_2dev", "evals_per_s_threads", "compile_s")},
            "threads": n.get("threads"), "peer_evals_per_s": r["peer_evals_per_s"],
            "best_native": best(n), "best_analytic": best(a),
            "native_vs_analytic": best(n) / best(a), "native_vs_peer": best(n) / r["peer_evals_per_s"]}


def native_table(rows: list[dict]) -> str:
    batches = sorted({b for r in rows for d in (r["analytic"], r["native"]) for k in ("evals_per_s", "evals_per_s_2dev")
                      for b in d[k]}, key=int)
    out = ["| run | evals/s | " + " | ".join(f"batch {b}" for b in batches) + " |\n",
           "|---|---" + "|---" * len(batches) + "|\n"]
    fmt = lambda d, b: f"{d[b]:,.0f}" if b in d else "—"
    for r in rows:
        lines = (("closed form (XLA), 1 host device", r["analytic"]["evals_per_s"]),
                 ("closed form (XLA), 2 host devices", r["analytic"]["evals_per_s_2dev"]),
                 ("native walk, 1 host device", r["native"]["evals_per_s"]),
                 (f"native walk, 1 host device, {r['threads']} threads", r["native"]["evals_per_s_threads"]),
                 ("native walk, 2 host devices", r["native"]["evals_per_s_2dev"]))
        for what, d in lines:
            if d:
                out.append(f"| {r['label']} | {what} | " + " | ".join(fmt(d, b) for b in batches) + " |\n")
        out.append(f"| {r['label']} | MuJoCo peer (C MuJoCo + NumPy FS-IC, a process per core) | "
                   f"{r['peer_evals_per_s']:.1f} |" + " |" * (len(batches) - 1) + "\n")
    out.append("\n| run | best native evals/s | best closed form | native / closed form | native / peer |\n"
               "|---|---|---|---|---|\n")
    for r in rows:
        out.append(f"| {r['label']} | **{r['best_native']:,.0f}** | {r['best_analytic']:,.0f} | "
                   f"**{r['native_vs_analytic']:.2f}×** | **{r['native_vs_peer']:.0f}×** |\n")
    return "".join(out)


def compile_table(rows: list[dict]) -> str:
    head = ("| run | commit | protocol | total s | studies s | compile s | programs (from cache) | "
            "walking + passes s | tables and figures s |\n|---|---|---|---|---|---|---|---|---|\n")
    line = ("| {label} | `{commit}`{d} | {protocol} | **{total_s:.1f}** | {studies_s:.1f} | {compile_s:.1f} "
            "({share:.0%}) | {programs} ({from_cache}) | {walk_s:.1f} | {report_s:.1f} |\n")
    return head + "".join(line.format(**r, d=" (dirty)" if r["dirty"] else "", share=r["compile_s"] / r["total_s"])
                          for r in rows)


def rollout_table(rows: list[dict]) -> str:
    batches = sorted({b for r in rows for b in r["evals_per_s"]}, key=int)
    head = "| evals/s | " + " | ".join(f"batch {b}" for b in batches) + " | best / peer |\n"
    head += "|---" * (len(batches) + 2) + "|\n"
    fmt = lambda d, b: f"{d[b]:.0f}" if b in d else "—"
    out = []
    for r in rows:
        for key, what in (("evals_per_s", "1 host device"), ("evals_per_s_2dev", "2 host devices"),
                          ("mjx_evals_per_s", "MJX, 1 host device")):
            if r[key]:
                ratio = f"{r['ratio_vs_peer']:.1f}× (peer {r['peer_evals_per_s']:.1f})" if key == "evals_per_s" and \
                    r["ratio_vs_peer"] else ""
                out.append(f"| {r['label']}, {what} | " + " | ".join(fmt(r[key], b) for b in batches) + f" | {ratio} |\n")
    return head + "".join(out)


def _pairs(items: list[str]) -> list[tuple[str, Path]]:
    out = []
    for item in items:
        if "=" not in item:
            raise SystemExit(f"expected LABEL=PATH, got {item!r}")
        label, _, path = item.rpartition("=")  # a label may hold "=", a path does not
        if not Path(path).is_file():
            raise SystemExit(f"{label}: no such file {path}")
        out.append((label, Path(path)))
    return out


def main(argv=None) -> int:
    from hpcjax.report import readme

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reproduce", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--rollout", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--native", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--out", default="docs/results")
    ap.add_argument("--docs", default=".", help=readme.DOCS_HELP)
    a = ap.parse_args(argv)
    out = Path(a.out)
    old = out / "performance.json"
    data = json.loads(old.read_text()) if old.is_file() else {}
    given = {"reproduce": (a.reproduce, reproduce_row), "rollout": (a.rollout, rollout_row),
             "native": (a.native, native_row)}
    for section, (items, row) in given.items():
        rows = {r["label"]: r for r in data.get(section, [])}
        for label, path in _pairs(items):
            rows[label] = row(label, json.loads(path.read_text()))
        data[section] = list(rows.values())
    io.atomic_write_text(old, json.dumps(data, indent=1) + "\n")
    written = {}
    tables = {"reproduce": ("compile_table.md", compile_table), "rollout": ("rollout_table.md", rollout_table),
              "native": ("native_table.md", native_table)}
    for section, (name, render) in tables.items():
        if data[section] and given[section][0]:
            written[name] = render(data[section])
    for name, text in written.items():
        io.atomic_write_text(out / name, text)
        print(f"wrote {out / name}")
    if a.docs:
        for name, text in written.items():
            readme.fill_docs(Path(a.docs), f"{out.as_posix()}/{name}", text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
