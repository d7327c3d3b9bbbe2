"""The walker drawn: `simulate --animate` (matplotlib, any machine) and `--render`
(mujoco.Renderer where OpenGL exists); `import hpcjax` leaves JAX's settings alone."""
import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image, ImageChops

from hpcjax import cli
from hpcjax.env.rollout import Trace
from hpcjax.report import animate


def _frames(path):
    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(np.asarray(im.convert("RGB"), dtype=np.int16))
    return out


def _non_trivial(frames, min_frames):
    assert len(frames) >= min_frames
    assert all(f.std() > 20 for f in frames)  # drawn, not blank
    moving = sum(np.abs(a - b).max() > 0 for a, b in zip(frames, frames[1:]))
    assert moving >= len(frames) - 1  # every frame differs from the one before (time, walker)


def _walk(duration=1.0, dt=1e-3):
    """A synthetic trace: pelvis moving at 1.77 m/s, swinging hips and knees, phases cycling."""
    t = np.arange(0.0, duration, dt)
    hip = np.stack([0.35 * np.sin(2 * np.pi * t), 0.35 * np.sin(2 * np.pi * t + np.pi)], axis=1)
    knees = np.stack([-0.5 * (1 + np.sin(4 * np.pi * t)), -0.5 * (1 + np.cos(4 * np.pi * t))], axis=1)
    q = np.column_stack([1.77 * t, np.full_like(t, 0.9), knees])
    phase = np.stack([(t // 0.25 % 4), ((t + 0.5) // 0.25 % 4)], axis=1).astype(np.int32)
    return Trace(t=t, q=q, phase=phase, hip=hip, foot_load=np.zeros((len(t), 2)))


def test_skeleton_geometry():
    tr = _walk(0.01)
    sk = animate.skeleton(tr)
    for leg in sk["legs"]:  # both segments 0.5 m, foot sphere 0.45 m down the shank
        assert np.allclose(np.linalg.norm(leg["knee"] - sk["pelvis"], axis=1), 0.5)
        assert np.allclose(np.linalg.norm(leg["end"] - leg["knee"], axis=1), 0.5)
        assert np.allclose(np.linalg.norm(leg["foot"] - leg["knee"], axis=1), 0.45)
    # foot x = pelvis x + 0.5 (sin hip + sin(hip + knee)) (hpcjax.env.rollout.foot_x), prosthetic = right
    right = sk["legs"][0]
    assert np.allclose(right["end"][:, 0] - sk["pelvis"][:, 0],
                       0.5 * (np.sin(tr.hip[:, 1]) + np.sin(tr.hip[:, 1] + tr.q[:, 3])))


def test_animation_side_by_side_on_the_ramp(tmp_path):
    p = tmp_path / "two.gif"
    n = animate.animate(p, [_walk(), _walk()], ["before", "after"], slope=math.radians(11.5), fps=10, speed=1.0)
    frames = _frames(p)
    assert n == len(frames) == 10
    _non_trivial(frames, 10)
    assert frames[0].shape[1] > 1.8 * frames[0].shape[0]  # two panels side by side


def test_simulate_animate_cli(tmp_path, capsys):
    gif = tmp_path / "gait.gif"
    assert cli.main(["simulate", "--impedance", "target", "--animate", str(gif), "--fps", "4", "--speed", "1"]) == 0
    out = capsys.readouterr().out
    assert "valid gait: yes" in out
    # every number with its unit, rounded to what the simulator resolves (it printed 16-digit step lengths)
    import re

    assert not re.search(r"\d\.\d{4,}", out), out
    for unit in ("(deg)", "(of cycle)", " s ", " m ", " m/s", " mm"):
        assert unit in out, unit
    _non_trivial(_frames(gif), 8)  # 2.2 s at 4 frames per second


@pytest.mark.parametrize("flag, name, message", [("--animate", "gait.avi", "must end in .gif or .mp4"),
                                                 ("--render", "gait.jpg", "must end in .png or .gif or .mp4")])
def test_bad_file_names_refused_before_simulating(tmp_path, capsys, flag, name, message):
    assert cli.main(["simulate", flag, str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / name).exists()


def test_render_without_opengl_is_one_clear_error(monkeypatch, tmp_path):
    import mujoco

    def no_gl(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    with pytest.raises(animate.NoOpenGL, match=r"--render needs an OpenGL backend .*gladLoadGL error.*--animate"):
        animate.render(tmp_path / "r.png", _walk(0.2))
    assert not (tmp_path / "r.png").exists()


def test_render_where_opengl_exists(tmp_path):
    """mujoco.Renderer with MUJOCO_GL=egl in a fresh process (the backend is fixed at mujoco's
    import): a grid of frames, or the one-line error where this machine has no OpenGL."""
    png = tmp_path / "r.png"
    code = ("import os; os.environ.setdefault('MUJOCO_GL', 'egl'); import sys, numpy as np; sys.path.insert(0, 'tests');"
            "from test_animate import _walk; from hpcjax.report import animate;"
            f"print(animate.render({str(png)!r}, _walk(0.5)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    if r.returncode == 0:
        im = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
        assert r.stdout.strip() == "6" and im.shape == (720, 1920, 3) and im.std() > 10
    else:
        assert "NoOpenGL" in r.stderr and "--render needs an OpenGL backend" in r.stderr


def test_import_changes_no_jax_setting():
    code = ("import jax; c0 = jax.config.jax_compilation_cache_dir; a0 = jax.config.jax_enable_x64\n"
            "import hpcjax; a = jax.config.jax_enable_x64; c = jax.config.jax_compilation_cache_dir == c0 and a == a0;"
            "from hpcjax.sim import model\n"
            "try:\n    model.load(); raise SystemExit('model.load ran in float32')\n"
            "except RuntimeError as e:\n    assert 'hpcjax.configure()' in str(e)\n"
            "hpcjax.configure(cache=False); print(a, c, jax.config.jax_enable_x64, model.load().q0.dtype)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["False", "True", "True", "float64"]
