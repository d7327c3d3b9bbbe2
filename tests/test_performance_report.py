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
