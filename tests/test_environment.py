"""The installed set works together and says what it is: matching MuJoCo/MJX release lines,
a clear message when they do not match, `hpcjax --version`, provenance in every run's files,
and an MJX-backed `simulate` that gives the default backend's features."""
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hpcjax import cli, provenance

ROOT = Path(__file__).resolve().parent.parent


def _pins(text: str) -> dict:
    """{name: specifier} of the dependencies in pyproject.toml."""
    deps = tomllib.loads(text)["project"]["dependencies"]
    out = {}
    for d in deps:
        m = re.match(r"([A-Za-z0-9_.-]+)\s*(.*)", d)
        out[m.group(1).lower()] = m.group(2)
    return out


def _lock() -> dict:
    lines = (ROOT / "requirements-lock.txt").read_text().splitlines()
    return dict(re.match(r"([A-Za-z0-9_.-]+)==(\S+)", ln).groups() for ln in lines if re.match(r"[A-Za-z0-9]", ln))


def test_mujoco_and_mjx_are_pinned_to_one_release_line():
    pins = _pins((ROOT / "pyproject.toml").read_text())
    assert pins["mujoco"] == pins["mujoco-mjx"], "mujoco and mujoco-mjx must share one range"
    lock = _lock()
    assert lock["mujoco"] == lock["mujoco-mjx"] == lock["mujoco-core"]
    assert lock["jax"] == lock["jaxlib"]


def test_installed_set_is_the_locked_one_for_the_engine():
    lock = _lock()
    for dist in ("jax", "jaxlib", "mujoco", "mujoco-mjx"):
        assert provenance.version(dist) == lock[dist], f"{dist}: installed {provenance.version(dist)}, lock {lock[dist]}"
    assert provenance.mjx_mismatch(provenance.version("mujoco"), provenance.version("mujoco-mjx")) is None


@pytest.mark.parametrize("engine, mjx, ok", [
    ("4.1.0", "4.1.0", True), ("4.1.2", "4.1.0", True), ("4.1.0", "3.17.0", False), ("3.3.7", "3.4.0", False),
    (None, "4.1.0", False), ("4.1.0", None, False),
])
def test_mjx_mismatch_names_both_versions_and_the_fix(engine, mjx, ok):
    msg = provenance.mjx_mismatch(engine, mjx)
    if ok:
        assert msg is None
    else:
        assert "mujoco-mjx" in msg and "pip install" in msg
        if engine and mjx:
            assert engine in msg and mjx in msg


def test_mismatched_pair_is_a_clear_cli_error(monkeypatch, capsys):
    """The check runs when the MJX backend is first used; the CLI prints it, no traceback."""
    monkeypatch.setattr(provenance, "version", lambda d: "3.17.0" if d == "mujoco-mjx" else "4.1.0")
    import hpcjax.sim

    monkeypatch.delitem(sys.modules, "hpcjax.sim.mjx_terms", raising=False)
    monkeypatch.delattr(hpcjax.sim, "mjx_terms", raising=False)  # else `from hpcjax.sim import mjx_terms` reuses it
    assert cli.main(["simulate", "--backend", "mjx", "--json"]) == 2
    err = capsys.readouterr().err
    assert "mujoco 4.1.0 and mujoco-mjx 3.17.0" in err and "Traceback" not in err


def test_version_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "hpcjax", "--version"], capture_output=True, text=True, check=True)
    for dist in ("hpcjax", "jax", "jaxlib", "mujoco", "mujoco-mjx", "flax", "optax", "orbax-checkpoint"):
        assert re.search(rf"^\s*{re.escape(dist)}\s+\d", out.stdout, re.M), f"{dist} missing from --version"
    h = subprocess.run([sys.executable, "-m", "hpcjax", "--help"], capture_output=True, text=True, check=True)
    assert "simulate" in h.stdout and "train" in h.stdout


def test_help_and_version_import_no_jax_and_host_devices_come_first():
    """`hpcjax --help` and `--version` parse before anything imports JAX (they stay fast); a
    command that computes splits the CPU (use_host_devices) before JAX is imported, and its
    parsing configures float64 first."""
    code = """if True:
        import contextlib, io, sys
        import hpcjax
        from hpcjax import cli
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert cli.main(["--help"]) == 0 and cli.main(["--version"]) == 0
            assert cli.main(["train", "--help"]) == 0
        assert "sweep" in out.getvalue() and "jaxlib" in out.getvalue() and "--eval-steps" in out.getvalue()
        assert "jax" in sys.modules  # train's flags come from the JAX-using modules
        """
    # --help and --version alone: no JAX, no NumPy
    light = ("import contextlib, io, sys\nfrom hpcjax import cli\nwith contextlib.redirect_stdout(io.StringIO()):\n"
             "    assert cli.main(['--help']) == 0 and cli.main(['--version']) == 0\n"
             "    assert cli.main(['--bogus']) == 2 and cli.main([]) == 2\n"
             "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'numpy', 'mujoco'))\n"
             "assert not heavy, heavy\n")
    subprocess.run([sys.executable, "-c", light], check=True, env=_env_without_devices())
    subprocess.run([sys.executable, "-c", code], check=True, env=_env_without_devices())
    order = """if True:
        import sys
        import hpcjax
        from hpcjax import cli
        seen, real = [], hpcjax.use_host_devices
        hpcjax.use_host_devices = lambda: (seen.append("jax" in sys.modules), real())[1]
        assert cli.main(["simulate", "--substeps", "0"]) == 2  # refused after parsing, before computing
        import jax
        assert seen == [False] and jax.config.jax_enable_x64
        assert "--xla_force_host_platform_device_count=3" in __import__("os").environ["XLA_FLAGS"]
        """
    subprocess.run([sys.executable, "-c", order], check=True, env=_env_without_devices(HPCJAX_HOST_DEVICES="3"))


@pytest.mark.parametrize("jax_dir", [True, False])
def test_jax_environment_settings_of_the_user_win(tmp_path, jax_dir):
    """JAX_COMPILATION_CACHE_DIR (else HPCJAX_CACHE_DIR) is the cache programs are written to,
    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS its threshold, and the user's XLA_FLAGS and
    JAX_PLATFORMS survive use_host_devices and configure."""
    jax_cache, hpcjax_cache = tmp_path / "jax_cache", tmp_path / "hpcjax_cache"
    env = _env_without_devices(HPCJAX_CACHE_DIR=str(hpcjax_cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
                               XLA_FLAGS="--xla_cpu_multi_thread_eigen=false", JAX_PLATFORMS="cpu")
    env.pop("HPCJAX_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the user's own would be the cache of both cases
    if jax_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = str(jax_cache)
    code = ("import hpcjax, json, os; hpcjax.use_host_devices(2); hpcjax.configure(); import jax\n"
            "jax.jit(lambda x: x * 2.0 + 1.0)(jax.numpy.arange(3.0)).block_until_ready()\n"
            "print(json.dumps({'dir': jax.config.jax_compilation_cache_dir, 'devices': jax.local_device_count(),"
            " 'min_s': jax.config.jax_persistent_cache_min_compile_time_secs, 'backend': jax.default_backend(),"
            " 'XLA_FLAGS': os.environ['XLA_FLAGS'], 'JAX_PLATFORMS': os.environ['JAX_PLATFORMS']}))")
    got = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                    check=True).stdout)
    used, unused = (jax_cache, hpcjax_cache) if jax_dir else (hpcjax_cache, jax_cache)
    assert got["dir"] == str(used) and got["min_s"] == 0
    assert any(used.iterdir()) and not unused.exists()  # the program was written to the user's folder
    assert got["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=false --xla_force_host_platform_device_count=2"
    assert got["devices"] == 2 and got["JAX_PLATFORMS"] == "cpu" and got["backend"] == "cpu"


def test_the_suite_runs_under_its_own_settings_not_the_users():
    """tests/conftest.py clears the user's JAX_*, XLA_* and HPCJAX_* variables before JAX starts
    (a JAX_COMPILATION_CACHE_DIR of the user's once failed the test above) and sets its own;
    the cache folders HPCJAX_CACHE_DIR and HPCJAX_KERNEL_CACHE are kept, as they change no result."""
    import os

    import conftest

    found = {k for k in os.environ if k.startswith(("JAX_", "XLA_", "HPCJAX_"))} - set(conftest.KEPT)
    assert found <= {"JAX_PLATFORMS", "XLA_FLAGS", "HPCJAX_HOST_DEVICES"}, found
    assert os.environ["JAX_PLATFORMS"] == "cpu"


def test_mjx_import_prints_no_warp_noise():
    code = "import hpcjax.sim.mjx_terms"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "warp" not in out.stdout + out.stderr


def test_provenance_record():
    rec = provenance.record()
    assert rec["versions"]["mujoco-mjx"] == provenance.version("mujoco-mjx")
    assert rec["versions"]["hpcjax"] == provenance.version("hpcjax")
    if (ROOT / ".git").exists():
        assert re.fullmatch(r"[0-9a-f]{40}", rec["git_commit"] or "")


def test_simulate_mjx_backend_gives_the_default_features(capsys):
    """`hpcjax simulate --backend mjx --json` (and `--backend native`, where a C++ compiler
    is found) equals the closed-form backend's output."""
    from hpcjax.sim import native

    backends = ("analytic", "mjx") + (("native",) if native.available() else ())
    out = {}
    for backend in backends:
        assert cli.main(["simulate", "--impedance", "target", "--backend", backend, "--json"]) == 0
        out[backend] = json.loads(capsys.readouterr().out)
    flat = lambda d, p="": {f"{p}{k}": v for k0, v0 in d.items() for k, v in (flat(v0, f"{k0}.").items()
                            if isinstance(v0, dict) else [(k0, v0)])}
    a = out["analytic"]
    for other in backends[1:]:
        m = out[other]
        assert a["valid"] and m["valid"]
        assert a["status"] == m["status"]
        fa, fm = flat(a), flat(m)
        assert fa.keys() == fm.keys()
        for k in fa:
            if isinstance(fa[k], (int, float)) and not isinstance(fa[k], bool):
                np.testing.assert_allclose(fm[k], fa[k], rtol=0, atol=1e-8, err_msg=f"{other}: {k}")
            elif isinstance(fa[k], list):
                np.testing.assert_allclose(np.asarray(fm[k], float), np.asarray(fa[k], float), rtol=0, atol=1e-8,
                                           err_msg=f"{other}: {k}")
            else:
                assert fm[k] == fa[k], f"{other}: {k}"


def _env_without_devices(**extra):
    import os

    env = {k: v for k, v in os.environ.items() if k != "HPCJAX_HOST_DEVICES"}
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if "host_platform_device_count" not in f)
    env["JAX_PLATFORMS"] = "cpu"
    env.update(extra)
    return env


def test_command_uses_one_host_device_per_core():
    """`hpcjax` splits the CPU into os.cpu_count() JAX devices before JAX starts, unless
    HPCJAX_HOST_DEVICES or XLA_FLAGS already say how many."""
    import os

    code = ("import hpcjax, os; n = hpcjax.use_host_devices(); import jax; "
            "print(n, jax.local_device_count(), os.cpu_count())")
    out = subprocess.run([sys.executable, "-c", code], env=_env_without_devices(), capture_output=True, text=True, check=True)
    n, count, cores = map(int, out.stdout.split())
    assert n == count == cores == os.cpu_count()
    out = subprocess.run([sys.executable, "-c", code], env=_env_without_devices(HPCJAX_HOST_DEVICES="1"),
                         capture_output=True, text=True, check=True)
    assert out.stdout.split()[:2] == ["1", "1"]
    env = _env_without_devices(HPCJAX_HOST_DEVICES="3")
    env["XLA_FLAGS"] = (env["XLA_FLAGS"] + " --xla_force_host_platform_device_count=2").strip()
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[:2] == ["0", "2"]  # the flag already there wins


def test_bad_host_device_count_is_a_clear_error():
    p = subprocess.run([sys.executable, "-m", "hpcjax", "simulate", "--json"], env=_env_without_devices(HPCJAX_HOST_DEVICES="two"),
                       capture_output=True, text=True)
    assert p.returncode == 2 and "HPCJAX_HOST_DEVICES='two'" in p.stderr and "Traceback" not in p.stderr
