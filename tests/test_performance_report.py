"""report.performance: the performance page's tables come from the runs' own files."""
import json

from hpcjax.report import performance


def _reproduce(total, compile_s, cached):
    run = {"compile_s": compile_s, "run_s": 0.5, "eval_s": 0.25,
           "compiled": {"chunk": {"compile_s": compile_s, "from_cache": cached}, "put": {"compile_s": 0.0, "from_cache": False}}}
    return {"protocol": "/x/experiments/reproduce_quick.toml", "total_s": total, "studies_s": total - 10.0,
            "report_s": 10.0, "provenance": {"git_commit": "abcdef0123", "git_dirty": False},
            "studies": {"a": {"skipped": False, "run": run}, "b": {"skipped": True, "run": run}}}


def test_the_tables_hold_the_runs_numbers(tmp_path):
    (tmp_path / "r.json").write_text(json.dumps(_reproduce(61.25, 20.5, True)))
    roll = {"evals_per_s": {"16": 400.4, "64": 612.6}, "evals_per_s_2dev": {"64": 1101.2}, "peer_evals_per_s": 30.0,
            "ratio_vs_peer": 36.7, "compiler_options": {"xla_cpu_prefer_vector_width": 64}, "mjx": {"evals_per_s": {"64": 300.2}}}
    (tmp_path / "o.json").write_text(json.dumps(roll))
    out = tmp_path / "results"
    assert performance.main(["--reproduce", f"now={tmp_path / 'r.json'}", "--rollout", f"engine={tmp_path / 'o.json'}",
                             "--out", str(out), "--docs", ""]) == 0
    data = json.loads((out / "performance.json").read_text())
    row = data["reproduce"][0]
    assert (row["commit"], row["total_s"], row["compile_s"], row["programs"], row["from_cache"]) == ("abcdef0", 61.25, 20.5, 2, 1)
    assert row["walk_s"] == 0.75  # the skipped study is not counted
    table = (out / "compile_table.md").read_text()
    assert "| now | `abcdef0` | reproduce_quick.toml | **61.2** |" in table and "20.5 (33%)" in table
    rt = (out / "rollout_table.md").read_text()
    assert "| engine, 1 host device | 400 | 613 | 36.7× (peer 30.0) |" in rt
    assert "| engine, 2 host devices | — | 1101 |  |" in rt and "| engine, MJX, 1 host device | — | 300 |  |" in rt


def _both(native_64, analytic_64):
    side = lambda e: {"evals_per_s": {"16": e / 2, "64": e}, "evals_per_s_2dev": {"64": 1.5 * e}, "compile_s": {"64": 3.0}}
    n = side(native_64)
    n["evals_per_s_threads"], n["threads"] = {"64": 1.8 * native_64}, 2
    return {"cpu": "x", "date": "d", "repeats": 5, "peer_evals_per_s": 25.0, "analytic": side(analytic_64), "native": n}


def test_the_native_table_holds_the_runs_ratios_and_rows_merge_by_label(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(_both(2000.0, 500.0)))
    (tmp_path / "b.json").write_text(json.dumps(_both(1000.0, 400.0)))
    (tmp_path / "r.json").write_text(json.dumps(_reproduce(61.25, 20.5, True)))
    out = tmp_path / "results"
    args = ["--out", str(out), "--docs", ""]
    assert performance.main(["--native", f"first={tmp_path / 'a.json'}", "--reproduce", f"cold={tmp_path / 'r.json'}", *args]) == 0
    # a second call with another label keeps the first's rows (its files may be gone by then)
    (tmp_path / "a.json").unlink()
    assert performance.main(["--native", f"second={tmp_path / 'b.json'}", *args]) == 0
    data = json.loads((out / "performance.json").read_text())
    assert [r["label"] for r in data["native"]] == ["first", "second"] and data["reproduce"][0]["label"] == "cold"
    first = data["native"][0]
    # best native: 2 threads at batch 64 (3600); best closed form: 2 devices (750)
    assert (first["best_native"], first["best_analytic"], first["native_vs_analytic"], first["native_vs_peer"]) == \
           (3600.0, 750.0, 4.8, 144.0)
    table = (out / "native_table.md").read_text()
    assert "| first | native walk, 1 host device, 2 threads | — | 3,600 |" in table
    assert "| first | **3,600** | 750 | **4.80×** | **144×** |" in table
    assert "| second | **1,800** | 600 | **3.00×** | **72×** |" in table
    # the same label again replaces its row
    (tmp_path / "c.json").write_text(json.dumps(_both(3000.0, 500.0)))
    assert performance.main(["--native", f"second={tmp_path / 'c.json'}", *args]) == 0
    rows = json.loads((out / "performance.json").read_text())["native"]
    assert [r["label"] for r in rows] == ["first", "second"] and rows[1]["best_native"] == 5400.0
