"""Hostile input, third round (issue 34), by class: bad numbers, bad files, bad folders, damaged
outputs, signals, huge sizes. Each case asserts the class of its outcome: a clean refusal (exit
2, one line naming the file, key or flag and the problem, nothing created or changed: the
helpers of tests/test_bad_input.py) or, for a signal, one line and 128 + signal.

The cases of the command line run in-process (`hpcjax.cli.main`); those of the Python API call
the builders, `hpcjax.run.execute` and `hpcjax.load` as a user would. The signal cases that need
a process wait for an event (the child's "held" line: tests/held.py), never for a time."""
import gc
import json
import os
import shutil
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import hpcjax
from hpcjax import cli, io
from hpcjax.env import human, rollout
from hpcjax.run import checks
from hpcjax.run import spec as specs
from test_bad_input import QUICK, ROOT, assert_same_records, checksums, finished, records, refused, run_cli, train  # noqa: F401
from test_signal_matrix import default_dispositions  # noqa: F401 (the fixture: SIGINT, SIGTERM, SIGHUP as in a shell)

GB = 10**9
WEIGHTS = human.WEIGHTS_PATH
TRAIN_KW = dict(algo="cmarl", task="level", impedances=str(QUICK), rows="0:1", seeds=1, steps=4, chunk=2, eval_steps=2)


@pytest.fixture(autouse=True)
def sixteen_gb(monkeypatch):
    """The memory bound read from a machine of 16 GB, wherever the tests run."""
    monkeypatch.setattr(checks, "machine_memory", lambda: 16 * GB)


def sweep_file(folder, name="s", **over) -> Path:
    data = {"name": name, "algos": ["cmarl"], "tasks": ["level"], "seeds": [0], "steps": 4, "chunk": 2,
            "eval_steps": 2, "impedances": {"file": str(QUICK), "rows": "0:1"}, **over}
    path = Path(folder) / "sweep.json"
    path.write_text(json.dumps(data))
    return path


# ----------------------------------------------------------------------------- bad files: weights


def _weights(folder: Path, kind: str) -> Path:
    """A human weights file damaged in one way."""
    good = WEIGHTS.read_bytes()
    path = folder / f"w-{kind}.npz"
    if kind == "npy":
        path = folder / "w.npy"
        np.save(path, np.zeros(3))
    elif kind == "npy-named-npz":
        np.save(folder / "x.npy", np.zeros(3))
        (folder / "x.npy").rename(path)
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "head-only":
        path.write_bytes(good[:40])
    elif kind == "crc":
        with zipfile.ZipFile(WEIGHTS) as z:
            info = z.infolist()[0]
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        b = bytearray(good)
        b[start + info.compress_size // 2] ^= 0xFF
        path.write_bytes(bytes(b))
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("actor,critic\n1,2\n")
    elif kind == "foreign":
        np.savez(path, a=np.zeros(3))
    elif kind == "wrong-shape":
        with np.load(WEIGHTS) as z:
            w = {k: z[k] for k in z.files}
        k = next(k for k in w if k.startswith("actor/"))
        w[k] = np.zeros((1, 1))
        np.savez(path, **w)
    elif kind == "nan":
        with np.load(WEIGHTS) as z:
            w = {k: z[k] for k in z.files}
        k = next(k for k in w if k.startswith("critic/"))
        w[k] = np.full(w[k].shape, np.nan)
        np.savez(path, **w)
    elif kind == "folder":
        path.mkdir()
    elif kind == "missing":
        pass
    return path


WEIGHT_DAMAGE = {"npy": "a .npy array", "npy-named-npz": "a .npy array", "truncated": "unreadable human weights",
                 "head-only": "unreadable human weights", "crc": "CRC", "empty": "empty", "text": "not a zip archive",
                 "foreign": "lack", "wrong-shape": "shape", "nan": "not all finite", "folder": "not found",
                 "missing": "not found"}


class TestBadFiles:
    @pytest.mark.parametrize("kind", list(WEIGHT_DAMAGE))
    def test_a_damaged_weights_file_is_one_line(self, tmp_path, capsys, kind):
        """.npy, truncated, CRC-damaged, empty, text, foreign, misshapen, non-finite: named by
        human_weights and path, before anything is written (was a traceback)."""
        w = _weights(tmp_path, kind)
        out = tmp_path / "run"
        refused(capsys, train(out, "--set", "human=authors", "--set", f"human_weights={w}"), "human_weights", w,
                WEIGHT_DAMAGE[kind], folder=out)

    @pytest.mark.parametrize("kind", ["npy", "truncated", "crc"])
    def test_in_a_sweep_variant(self, tmp_path, capsys, kind):
        w = _weights(tmp_path, kind)
        path = sweep_file(tmp_path, variants={"a": {"human": "authors", "human_weights": str(w)}})
        out = tmp_path / "sweep"
        refused(capsys, ["sweep", "--config", path, "--out", out, "--quiet"], "variants.a", "human_weights", w,
                folder=out)

    @pytest.mark.parametrize("kind", ["npy", "crc", "foreign"])
    def test_the_python_api_names_the_file(self, tmp_path, kind):
        w = _weights(tmp_path, kind)
        with pytest.raises(ValueError, match="human_weights: .*" + str(w.name)):
            specs.for_train(**TRAIN_KW, overrides={"human": "authors", "human_weights": str(w)})

    @pytest.mark.parametrize("kind", ["truncated", "crc", "npy"])
    def test_the_npz_reader_reads_every_member(self, tmp_path, kind):
        """hpcjax.io.read_npz, the one reader of weights and records: a damage anywhere is named."""
        w = _weights(tmp_path, kind)
        with pytest.raises(ValueError, match=str(w)):
            io.read_npz(w, "human weights")


def _input(folder: Path, kind: str) -> Path:
    """An input file that is none: binary, a folder, a byte-order mark alone, NUL bytes."""
    path = folder / {"binary-toml": "c.toml", "binary-json": "c.json", "folder": "c.toml", "bom-only": "c.json",
                     "binary-csv": "i.csv", "nul-csv": "i.csv", "folder-csv": "i.csv"}[kind]
    if kind.startswith("binary"):
        path.write_bytes(bytes(range(128, 256)) * 20)
    elif kind.startswith("folder"):
        path.mkdir()
    elif kind == "bom-only":
        path.write_bytes(b"\xef\xbb\xbf")
    elif kind == "nul-csv":
        path.write_bytes(b"a\0b\n")
    return path


INPUTS = [  # (command, file kind, what the line says)
    ("train --config", "binary-toml", "malformed config file"), ("train --config", "binary-json", "malformed config file"),
    ("train --config", "folder", "not found"), ("train --config", "bom-only", "malformed config file"),
    ("sweep --config", "binary-json", "malformed sweep file"), ("sweep --config", "folder", "not found"),
    ("sweep --config", "bom-only", "malformed sweep file"),
    ("train --impedances", "binary-csv", "not a text CSV"), ("train --impedances", "nul-csv", "missing columns"),
    ("train --impedances", "folder-csv", "not found"), ("simulate --impedance", "binary-csv", "not a text CSV"),
    ("simulate --impedance", "nul-csv", "missing columns"),
]


class TestBadInputFiles:
    @pytest.mark.parametrize("command, kind, words", INPUTS, ids=[f"{c.split()[0]}{c.split()[1]}-{k}" for c, k, _ in INPUTS])
    def test_an_input_that_is_no_such_file_is_one_line(self, tmp_path, capsys, command, kind, words):
        path = _input(tmp_path, kind)
        out = tmp_path / "out"
        cmd, flag = command.split()
        if cmd == "simulate":
            argv = ["simulate", flag, path]
        elif cmd == "sweep":
            argv = ["sweep", flag, path, "--out", out, "--quiet"]
        else:
            argv = [a if a != str(QUICK) or flag != "--impedances" else path for a in train(out)]
            argv = argv + [flag, path] if flag == "--config" else argv
        refused(capsys, argv, path.name, words, folder=out)

    @pytest.mark.parametrize("kind", ["binary-csv", "folder"])
    def test_report_of_what_is_no_run_folder(self, tmp_path, capsys, kind):
        path = _input(tmp_path, kind)
        refused(capsys, ["report", path], path.name, "folder", folder=tmp_path)


# ----------------------------------------------------------------------------- bad numbers


class TestBadNumbers:
    @pytest.mark.parametrize("value", ["0", "1", "10001", "1000000000", "2.5", "-3", "nan", "true"])
    def test_cmaes_population_is_bounded_at_its_field(self, tmp_path, capsys, value):
        out = tmp_path / "run"
        refused(capsys, ["train", "--algo", "cmaes", *train(out)[3:], "--set", f"learn.cmaes_population={value}"],
                "learn.cmaes_population", folder=out)

    @pytest.mark.parametrize("kw, names", [
        (dict(seeds=0), ["--seeds", ">= 1"]),
        (dict(seeds=True), ["--seeds", "True"]),
        (dict(seeds=2.0), ["--seeds", "2.0"]),
        (dict(seeds="4"), ["--seeds", "'4'"]),
        (dict(steps=-1), ["--steps", "-1"]),
        (dict(steps=4, chunk=3), ["--chunk 3", "divide"]),
        (dict(seed0=-1), ["--seed0", "-1"]),
        (dict(seed0=2**32 - 1, seeds=2), ["--seed0", "2**32"]),
        (dict(eval_steps=-1), ["--eval-steps", "-1"]),
        (dict(keep_walks=-1), ["--keep-walks", "-1"]),
        (dict(keep_walks=2, eval_steps=0), ["--keep-walks 2", "evaluation pass"]),
        (dict(checkpoint_every=0), ["--checkpoint-every", ">= 1"]),
        (dict(rows="0:99"), ["--rows"]),
        (dict(algo="cmae"), ["cmae", "did you mean"]),
        (dict(task="levl"), ["levl"]),
        (dict(protocol="paper"), ["--protocol", "paper"]),
    ])
    def test_the_train_builder_refuses_by_name(self, kw, names):
        with pytest.raises(ValueError) as e:
            specs.for_train(**{**TRAIN_KW, **kw})
        for n in names:
            assert n in str(e.value), (n, str(e.value))

    @pytest.mark.parametrize("kw, key", [
        (dict(substeps=0), "substeps"), (dict(substeps=2.5), "substeps"), (dict(tick=0.0), "tick"),
        (dict(duration=-1.0), "duration"), (dict(duration=1e9), "duration"), (dict(backend="gpu"), "backend"),
        (dict(integrator="rk4"), "integrator"), (dict(feature_rate=float("nan")), "feature_rate"),
        (dict(ref_step=float("inf")), "ref_step"), (dict(sensor_noise_deg=-1.0), "sensor_noise_deg"),
    ])
    def test_a_simconfig_out_of_range_is_named_before_it_runs(self, walker, kw, key):
        """rollout.simulate checks its SimConfig at trace time (SimConfig(substeps=0) ran)."""
        import jax
        from hpcjax.sim import tasks

        with pytest.raises(ValueError, match=f"SimConfig: {key} ="):
            jax.eval_shape(lambda i: rollout.simulate(walker, rollout.SimConfig(**kw), tasks.get("level"), i),
                           np.zeros(12))

    @pytest.mark.parametrize("over, names", [
        (dict(seeds=[]), ["seeds"]),
        (dict(steps=0), ["'steps'"]),
        (dict(chunk=3), ["'chunk'", "divide"]),
        (dict(grid={"learn": {"gamma": [0.5, float("nan")]}}), ["learn.gamma"]),
        (dict(grid={"learn": {"gamma": [0.5, 1.5]}}), ["learn.gamma", "1.5"]),
        (dict(grid={"learn": {"cmaes_population": [2, 3]}}), ["learn.cmaes_population"]),
        (dict(keep_walks=-1), ["keep_walks"]),
        (dict(name=""), ["'name'"]),
    ])
    def test_the_sweep_builder_refuses_by_name(self, tmp_path, over, names):
        with pytest.raises(ValueError) as e:
            specs.for_sweep(sweep_file(tmp_path, **over))
        for n in names:
            assert n in str(e.value), (n, str(e.value))


# ----------------------------------------------------------------------------- huge sizes


class TestHugeSizes:
    @pytest.mark.parametrize("grid, names", [
        ({"learn": {"gamma": list(np.linspace(0.1, 0.9, 1000)), "lr_critic": list(np.linspace(0.01, 0.1, 1000))}},
         ["1000000 grid points", "more than 10000"]),  # was minutes of checking with no output
        ({"learn": {"gamma": list(np.linspace(0.1, 0.9, 101)), "lr_critic": list(np.linspace(0.01, 0.1, 100))}},
         ["10100 grid points"]),
    ])
    def test_a_huge_grid_is_refused_before_its_points_are_checked(self, tmp_path, capsys, grid, names):
        out = tmp_path / "sweep"
        path = sweep_file(tmp_path, grid=grid)
        refused(capsys, ["sweep", "--config", path, "--out", out, "--quiet"], "sweep:", *names, folder=out)

    def test_points_times_seeds_times_rows_is_bounded(self, tmp_path, capsys):
        out = tmp_path / "sweep"
        path = sweep_file(tmp_path, seeds=list(range(1000)), impedances={"file": str(QUICK), "rows": "0:8"},
                          grid={"learn": {"gamma": list(np.linspace(0.1, 0.9, 200))}})
        refused(capsys, ["sweep", "--config", path, "--out", out, "--quiet"], "1600000 trials per group", folder=out)

    @pytest.mark.parametrize("argv, names", [
        (["--algo", "cmarl", "--seeds", "2000000"], ["--seeds 2000000", "more than 1000000"]),
        (["--algo", "maddpg", "--seeds", "100000"], ["--algo maddpg", "bytes of state", "a smaller learner"]),
        (["--algo", "cmaes", "--seeds", "100000", "--set", "learn.cmaes_population=10000"],
         ["--algo cmaes", "bytes of state"]),  # was an out-of-memory traceback asking for terabytes
        (["--algo", "cmarl", "--seeds", "20000", "--set", "conv_window=1000000", "--set", "conv_min=7"],
         ["bytes of state"]),  # the convergence window's history is state per trial
        (["--algo", "maddpg", "--seeds", "2000", "--set", "learn.maddpg_buffer=100000"], ["bytes of state"]),
    ])
    def test_the_trial_state_counts_in_the_memory_check(self, tmp_path, capsys, argv, names):
        out = tmp_path / "run"
        base = ["--impedances", str(QUICK), "--rows", "0:1", "--steps", "4", "--chunk", "2", "--eval-steps", "2"]
        refused(capsys, ["train", *argv, *base, "--out", out, "--quiet"], *names, folder=out)

    @pytest.mark.parametrize("over, names", [
        ({"seeds": 2_000_000}, ["[trials].seeds 2000000", "more than 1000000"]),
        ({"seeds": 300_000, "rows": "0:8"}, ["2400000 trials per group"]),
        ({"seeds": 100_000, "config": "maddpg.toml"}, ["bytes of state"]),
    ])
    def test_a_protocol_is_bounded_before_it_is_built(self, tmp_path, capsys, over, names):
        from test_hostile import protocol_file

        (tmp_path / "maddpg.toml").write_text("[learn]\nmaddpg_buffer = 4096\n")
        path = protocol_file(tmp_path, **over)
        if "config" in over:  # the benchmark's learner with a replay buffer
            path.write_text(path.read_text().replace('algorithms = ["cmarl"]', 'algorithms = ["maddpg"]'))
        out = tmp_path / "repro"
        refused(capsys, ["reproduce", "--config", path, "--out", out], *names, folder=out)

    def test_a_huge_grid_is_refused_by_the_python_api(self):
        data = json.loads(json.dumps({"name": "s", "algos": ["cmarl"], "tasks": ["level"], "seeds": [0], "steps": 4,
                                      "eval_steps": 2, "impedances": {"file": str(QUICK), "rows": "0:1"},
                                      "grid": {"learn": {"gamma": list(np.linspace(0.1, 0.9, 101)),
                                                         "lr_critic": list(np.linspace(0.01, 0.1, 100))}}}))
        with pytest.raises(ValueError, match="10100 grid points, more than 10000"):
            specs.for_sweep(data)

    def test_a_huge_population_is_refused_by_the_python_api(self):
        with pytest.raises(ValueError, match="bytes of state"):
            specs.for_train(**{**TRAIN_KW, "algo": "cmaes", "seeds": 100_000},
                            overrides={"learn.cmaes_population": 10_000})

    def test_the_state_estimate_grows_with_the_population(self):
        from hpcjax.train.config import TrialConfig

        cfg = TrialConfig()
        small = specs.state_bytes([cfg], ["cmaes"])
        big = specs.state_bytes([cfg.replace(learn=cfg.learn.replace(cmaes_population=1000))], ["cmaes"])
        assert big > small + 989 * 12 * 8


# ----------------------------------------------------------------------------- bad folders (the Python API)


def _meta_folder(tmp_path, **kw) -> tuple:
    """A spec and a folder holding its run's config.json (a run begun earlier)."""
    sp = specs.for_train(**{**TRAIN_KW, **kw})
    out = tmp_path / "run"
    out.mkdir()
    g = sp.groups[0]
    io.atomic_write_json(out / "config.json", sp.group_meta(g))
    return sp, out


class TestBadFolders:
    def test_execute_without_float64_writes_nothing(self, tmp_path):
        """hpcjax.run.execute before hpcjax.configure(): refused before the folder is checked,
        locked or written (it left config.json and .hpcjax.lock), naming hpcjax.configure()."""
        out = tmp_path / "run"
        code = (f"import hpcjax.run as r\nfrom hpcjax.run import spec\n"
                f"s = spec.for_train(**{TRAIN_KW!r})\n"
                f"try:\n    r.execute(s, {str(out)!r})\nexcept RuntimeError as e:\n    print(e)\n")
        env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
        assert p.returncode == 0, p.stderr
        assert "hpcjax.configure()" in p.stdout and "float64" in p.stdout
        assert not out.exists()

    @pytest.mark.parametrize("voice", ["api", "cli"])
    def test_a_begun_run_is_refused_in_the_callers_words(self, tmp_path, capsys, voice):
        sp, out = _meta_folder(tmp_path)
        before = checksums(out)
        if voice == "api":
            from hpcjax import run

            with pytest.raises(ValueError) as e:
                run.execute(sp, out, progress=False)
            msg = str(e.value)
            assert "resume=True" in msg and "another folder" in msg and "--" not in msg, msg
        else:
            msg = refused(capsys, train(out), "--resume", "another --out", folder=out)
            assert "resume=True" not in msg
        assert checksums(out) == before

    def test_a_resume_with_other_settings_speaks_the_api(self, tmp_path):
        from hpcjax import run

        _, out = _meta_folder(tmp_path)
        other = specs.for_train(**{**TRAIN_KW, "seeds": 2})
        with pytest.raises(ValueError, match=r"resume=True with different settings \(.*seeds"):
            run.execute(other, out, resume=True, progress=False)

    @pytest.mark.parametrize("make, names", [
        (lambda p: p.write_text("x"), ["out", "is a file"]),
        (lambda p: (p.mkdir(), (p / "notes.txt").write_text("mine")), ["is not empty", "another folder"]),
        (lambda p: (p.mkdir(), (p / "config.json").write_text("{not json")), ["malformed", "another folder"]),
        (lambda p: (p.mkdir(), (p / "config.json").write_text("[1, 2]")), ["not the settings file", "another folder"]),
    ])
    def test_the_python_api_refuses_a_folder_that_is_no_run_of_its_own(self, tmp_path, make, names):
        from hpcjax import run

        out = tmp_path / "run"
        make(out)
        before = checksums(out)
        with pytest.raises(ValueError) as e:
            run.execute(specs.for_train(**TRAIN_KW), out, progress=False)
        for n in names:
            assert n in str(e.value), (n, str(e.value))
        assert "--out" not in str(e.value)
        assert checksums(out) == before


    @pytest.mark.parametrize("make, words", [
        (lambda p: None, "no such folder"),
        (lambda p: p.write_text("x"), "no such folder"),
        (lambda p: p.mkdir(), "not a train run, sweep or reproduce folder"),
        (lambda p: (p.mkdir(), (p / "config.json").write_text("{}")), "no records yet"),
        (lambda p: (p.mkdir(), (p / "sweep.json").write_text("{}")), "the sweep has not finished"),
    ], ids=["missing", "a-file", "empty", "begun", "sweep-begun"])
    def test_load_of_what_holds_no_results_is_named(self, tmp_path, make, words):
        out = tmp_path / "run"
        make(out)
        with pytest.raises(ValueError, match=words):
            hpcjax.load(out)


# ----------------------------------------------------------------------------- damaged outputs


def _damage(run: Path, what: str) -> Path:
    """Damage one output file of a finished run; the path damaged."""
    rec, met, summ = run / "records.npz", run / "metrics.csv", run / "summary.json"
    text = met.read_text()
    if what == "records-foreign":
        np.savez(rec.with_suffix(".tmp.npz"), a=np.zeros(3))
        rec.with_suffix(".tmp.npz").replace(rec)
        return rec
    if what == "records-truncated":
        rec.write_bytes(rec.read_bytes()[:1000])
        return rec
    if what == "records-npy":
        np.save(run / "x.npy", np.zeros(3))
        (run / "x.npy").replace(rec)
        return rec
    if what == "records-empty":
        rec.write_bytes(b"")
        return rec
    if what == "metrics-binary":
        met.write_bytes(bytes(range(256)) * 8)
        return met
    if what == "metrics-nul":
        met.write_text(text + "\0\0\0")
        return met
    if what == "metrics-cut":  # a half-written file: a row cut short after its third column
        lines = text.splitlines(keepends=True)
        row = lines[len(lines) // 2]
        met.write_text("".join(lines[: len(lines) // 2]) + ",".join(row.split(",")[:3]) + ",pe")
        return met
    if what == "metrics-number":
        met.write_text(text.replace("stage_cost,", "stage_cost,x", 1))
        return met
    if what == "metrics-metric":
        met.write_text(text.replace("stage_cost", "stage_kost", 1))
        return met
    if what == "metrics-header":
        met.write_text("a,b,c\n" + "\n".join(text.splitlines()[1:]) + "\n")
        return met
    d = json.loads(summ.read_text())
    if what in ("summary-nan", "summary-inf", "summary-minus-inf"):
        d["cmarl"]["train"]["stage_cost"]["mean"] = {"summary-nan": "NaN", "summary-inf": "Infinity",
                                                       "summary-minus-inf": "-inf"}[what]
        summ.write_text(json.dumps(d))
        return summ
    if what == "summary-list":
        summ.write_text("[1, 2]")
        return summ
    if what == "summary-cut":
        summ.write_text(summ.read_text()[:50])
        return summ
    raise AssertionError(what)


DAMAGE = {"records-foreign": "not hpcjax records", "records-truncated": "unreadable records",
          "records-npy": "a .npy array", "records-empty": "empty", "metrics-binary": "not metrics.csv",
          "metrics-nul": "not metrics.csv", "metrics-cut": "cut short", "metrics-number": "not a number",
          "metrics-metric": "unknown metric", "metrics-header": "header", "summary-nan": "'NaN', not a number",
          "summary-inf": "'Infinity'", "summary-minus-inf": "'-inf'", "summary-list": "not a run summary",
          "summary-cut": "malformed"}


@pytest.mark.slow  # trains (the finished run): outside the quick tier
class TestDamagedOutputs:
    @pytest.mark.parametrize("what", list(DAMAGE))
    def test_report_names_the_file_and_the_damage(self, finished, tmp_path, capsys, what):  # noqa: F811
        run = tmp_path / "run"
        shutil.copytree(finished, run)
        if what.startswith("metrics"):
            (run / "summary.json").unlink()  # an unfinished run: report reads its metrics.csv
        path = _damage(run, what)
        refused(capsys, ["report", run], path, DAMAGE[what], folder=run)

    @pytest.mark.parametrize("what", list(DAMAGE))
    def test_load_names_the_file_and_the_damage(self, finished, tmp_path, what):  # noqa: F811
        run = tmp_path / "run"
        shutil.copytree(finished, run)
        path = _damage(run, what)
        with pytest.raises(ValueError) as e:
            hpcjax.load(run)
        assert str(path) in str(e.value) and DAMAGE[what].strip("'") in str(e.value), str(e.value)

    def test_load_reads_an_undamaged_run(self, finished):  # noqa: F811
        r = hpcjax.load(finished)
        assert len(r.trials) and len(r.progress) and r.summary["cmarl"]["train"]["trials"] == 1

    def test_a_row_cut_short_before_the_checkpoint_is_rewritten_on_resume(self, finished, tmp_path, capsys):  # noqa: F811
        """A run whose last metrics.csv row was cut short and whose checkpoint then committed: the
        resume writes the checkpoint's chunk's rows again, and metrics.csv is byte for byte the
        uninterrupted run's (the cut row was kept)."""
        out = tmp_path / "killed"
        shutil.copytree(finished, out)
        for name in ("summary.json", "records.npz", "trials.csv", "steps.csv.gz"):
            (out / name).unlink()
        shutil.rmtree(out / "checkpoints" / "2")
        lines = (out / "metrics.csv").read_text().splitlines(keepends=True)
        chunk1 = [x for x in lines if x.split(",")[1] == "1"]
        cut = lines[: 1 + len(chunk1)]
        (out / "metrics.csv").write_text("".join(cut[:-1]) + cut[-1][: len(cut[-1]) // 2])
        capsys.readouterr()
        assert run_cli(train(out, "--resume")) == 0
        assert (out / "metrics.csv").read_bytes() == (finished / "metrics.csv").read_bytes()
        assert_same_records(records(out), records(finished))


# ----------------------------------------------------------------------------- signals


CAUGHT = [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "stopped by SIGTERM"),
          (signal.SIGHUP, 129, "stopped by SIGHUP")]
IDS = ["SIGINT", "SIGTERM", "SIGHUP"]


class _Finaliser:
    def __init__(self, sig):
        self.sig = sig

    def __del__(self):
        os.kill(os.getpid(), self.sig)  # Python prints and drops an exception raised here
        for _ in range(1000):  # bytecode inside the finaliser, where a raise would be lost
            pass


def _signal_in_a_finaliser(sig):
    _Finaliser(sig)  # dropped at once: __del__ runs here
    for _ in range(10**8):  # the command goes on, as a run would; the signal stops it
        sum(range(10))
    return 0


def _signal_in_a_gc_callback(sig):
    def callback(phase, info):
        if phase == "start" and not sent:
            sent.append(sig)
            os.kill(os.getpid(), sig)  # as in JAX's _xla_gc_callback
            for _ in range(1000):
                pass
        elif phase == "stop" and sent:
            gc.callbacks.remove(callback)

    sent = []
    gc.callbacks.append(callback)
    gc.collect()
    for _ in range(10**8):
        sum(range(10))
    return 0


def _signal_then_import_error(sig):
    """What a C extension's initialisation does with a KeyboardInterrupt (jaxlib: an ImportError)."""
    try:
        os.kill(os.getpid(), sig)
        for _ in range(1000):
            pass
    except KeyboardInterrupt:
        raise ImportError("Encountered an error while initializing the extension.") from None


class TestSignals:
    @pytest.mark.parametrize("sig, code, word", CAUGHT, ids=IDS)
    @pytest.mark.parametrize("where", [_signal_in_a_finaliser, _signal_in_a_gc_callback, _signal_then_import_error],
                             ids=["finaliser", "gc-callback", "import-error"])
    def test_a_signal_where_python_would_drop_or_wrap_it_still_stops(self, capsys, monkeypatch, default_dispositions,
                                                                     sig, code, word, where):
        """In a __del__ or a gc callback (JAX's _xla_gc_callback: "Exception ignored", and the run
        went on to exit 0) or wrapped in an ImportError (SIGINT while jaxlib imports): one line,
        128 + signal, never swallowed."""
        monkeypatch.setattr(cli, "_simulate", lambda args: where(sig))
        capsys.readouterr()
        rc = cli.main(["simulate"])
        err = capsys.readouterr().err
        assert rc == code, err
        assert err.strip().splitlines() == [f"hpcjax simulate: {word}"], err

    @pytest.mark.parametrize("sig, code, word", CAUGHT, ids=IDS)
    def test_a_signal_while_parsing_is_one_line(self, capsys, monkeypatch, default_dispositions, sig, code, word):
        """hpcjax.configure() runs inside argparse (the chosen command's flags import JAX): a
        signal there was outside main's handling (a KeyboardInterrupt traceback)."""
        def configure(*a, **k):
            os.kill(os.getpid(), sig)

        monkeypatch.setattr(hpcjax, "configure", configure)
        capsys.readouterr()
        rc = cli.main(["train", "--help"])
        err = capsys.readouterr().err
        assert rc == code, err
        assert err.strip().splitlines() == [f"hpcjax train: {word}"], err

    def test_an_ignored_sigint_stays_ignored(self, capsys, monkeypatch, default_dispositions):
        signal.signal(signal.SIGINT, signal.SIG_IGN)

        def run(args):
            os.kill(os.getpid(), signal.SIGINT)
            return 0

        monkeypatch.setattr(cli, "_simulate", run)
        assert cli.main(["simulate"]) == 0
        assert capsys.readouterr().err == ""

    @pytest.mark.parametrize("sig, code, word", CAUGHT, ids=IDS)
    def test_before_main_the_command_stops_in_one_line(self, sig, code, word):
        """From the package's first line under the command (argv[0] "hpcjax"): importing the
        command line's modules is covered too. os.kill runs the handler before it returns (it
        checks for signals to its own process), so a line after it runs only if the signal did
        not stop the process: it exits 99, which the test refuses. The child starts from Python's
        defaults: a shell's background job (`cmd &`, nohup) inherits SIGINT and SIGHUP ignored, which
        the guard rightly leaves alone."""
        child = ("import os, signal, sys\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
                 "signal.signal(signal.SIGHUP, signal.SIG_DFL)\nsignal.signal(signal.SIGTERM, signal.SIG_DFL)\n"
                 "sys.argv[0] = 'hpcjax'\nimport hpcjax\n"
                 f"os.kill(os.getpid(), {int(sig)})\nsys.exit(99)\n")
        p = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.returncode == code, p.stderr
        assert p.stderr.strip().splitlines() == [f"hpcjax: {word}"], p.stderr

    def test_a_library_import_changes_no_signal(self):
        child = "import signal, hpcjax\nprint(signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)\n"
        p = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.stdout.strip() == "True", p.stderr


@pytest.mark.slow  # a child process that imports JAX and trains: outside the quick tier
class TestSignalsOfAProcess:
    @pytest.mark.parametrize("sig, code, word", CAUGHT[:2], ids=IDS[:2])
    @pytest.mark.parametrize("where, when", [
        ("hpcjax:configure", "before"),  # the signal lands while JAX and jaxlib import
        ("orbax.checkpoint.checkpoint_manager:CheckpointManager.save", "before"),  # during a checkpoint write
    ], ids=["jax-import", "checkpoint-write"])
    def test_one_line_and_the_exit_code(self, tmp_path, sig, code, word, where, when):
        import held

        out = tmp_path / "run"
        p = held.start(train(out), where, when, 1, hold=False)
        try:
            p.send_signal(sig)
            _, err = p.communicate(timeout=600)
        finally:
            p.kill()
        assert p.returncode == code, err
        lines = [x for x in err.splitlines() if x.strip()]
        assert len(lines) == 1 and lines[0].startswith("hpcjax train: " + word), err
        assert "Traceback" not in err and "Exception ignored" not in err, err
