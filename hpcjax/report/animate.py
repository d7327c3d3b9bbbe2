"""The walker itself, from a trace of one evaluation: a stick-figure animation drawn with
matplotlib (works on any machine) and a MuJoCo rendering of models/walker.xml (needs an
OpenGL backend: MUJOCO_GL=egl or osmesa).

Geometry (hpcjax.env.rollout.Trace; models/walker.xml): the pelvis is at (q[0],
PLATFORM_TOP + q[1]); each leg is a 0.5 m thigh at the hip angle and a 0.5 m shank at hip +
knee (flexion negative), so a segment of length 0.5 at angle a from the hip points along
(sin a, -cos a); the foot sphere (radius 0.05) is centred 0.45 m down the shank. The ground
is the platform surface y = PLATFORM_TOP + x tan(slope) (hpcjax.sim.dynamics.ground).

NumPy only (no jnp at module level): this is drawn after the trace is computed.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from hpcjax.control.fsic import PHASES

SEGMENT = 0.5  # m, thigh and shank (models/walker.xml)
FOOT_OFFSET, FOOT_RADIUS = 0.45, 0.05  # foot-sphere centre down the shank, its radius
PLATFORM_TOP = 0.025  # hpcjax.sim.model.PLATFORM_TOP (repeated: no jax import here)
# one strong colour per FS-IC phase (STF, STE, SWF, SWE)
PHASE_LINE_COLOURS = ("#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd")
LEGS = (("prosthetic (right)", 1, 3), ("intact (left)", 0, 2))  # (name, hip/phase column, q column)
ANIMATION_SUFFIXES = (".gif", ".mp4")
RENDER_SUFFIXES = (".png", ".gif", ".mp4")


def _np(trace):
    """A Trace with numpy leaves (accepts jax arrays)."""
    import jax

    return jax.tree.map(np.asarray, trace)


def skeleton(trace) -> dict:
    """World positions (N, 2) of the pelvis and, per leg [prosthetic, intact], knee, foot-sphere
    centre and shank end; the phase (N,) of each knee."""
    q, hip = np.asarray(trace.q, np.float64), np.asarray(trace.hip, np.float64)
    pelvis = np.stack([q[:, 0], PLATFORM_TOP + q[:, 1]], axis=-1)
    u = lambda a: np.stack([np.sin(a), -np.cos(a)], axis=-1)
    out = {"pelvis": pelvis, "legs": []}
    for name, col, qcol in LEGS:
        h, k = hip[:, col], q[:, qcol]
        knee = pelvis + SEGMENT * u(h)
        out["legs"].append({"name": name, "knee": knee, "foot": knee + FOOT_OFFSET * u(h + k),
                            "end": knee + SEGMENT * u(h + k), "phase": np.asarray(trace.phase[:, col], int),
                            "angle_deg": np.degrees(k)})
    return out


def surface_y(x, slope: float):
    return PLATFORM_TOP + np.asarray(x) * math.tan(slope)


def frame_indices(t, fps: float, speed: float) -> np.ndarray:
    """Trace samples shown at `fps` frames per second when `speed` simulated seconds pass per
    second of the animation (1 = real time)."""
    t = np.asarray(t)
    if not (fps > 0 and speed > 0):
        raise ValueError(f"fps {fps} and speed {speed} must be positive")
    step = speed / fps
    times = np.arange(t[0], t[-1] + 1e-9, step)
    if len(times) < 2:
        raise ValueError(f"fps {fps} at speed {speed} gives fewer than 2 frames over {t[-1] - t[0]:.2f} s")
    return np.unique(np.clip(np.searchsorted(t, times), 0, len(t) - 1))


def _check_path(path, suffixes, what):
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise ValueError(f"{what} {path}: the file name must end in {' or '.join(suffixes)}")
    if path.suffix.lower() == ".mp4":
        from matplotlib import animation

        if not animation.writers.is_available("ffmpeg"):
            raise ValueError(f"{what} {path}: writing .mp4 needs ffmpeg on PATH, which is not installed here; "
                             "write a .gif instead")
    return path


def animate(path, traces, labels, slope: float = 0.0, fps: float = 20.0, speed: float = 0.5,
            title: str = "", dpi: int = 90) -> int:
    """A stick-figure animation of one or more traces side by side (e.g. before and after
    tuning): the walker on its ground (the ramp on a slope), each shank and knee coloured by
    that knee's FS-IC phase, the time, and below each walker both knee angles over the run with
    a cursor. `speed` simulated seconds per second of animation (0.5: half speed). Writes a
    .gif (pillow) or .mp4 (ffmpeg); returns the number of frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation
    from matplotlib.lines import Line2D

    path = _check_path(path, ANIMATION_SUFFIXES, "animation")
    traces = [_np(tr) for tr in traces]
    if len(traces) != len(labels) or not traces:
        raise ValueError("animate: give one label per trace (and at least one trace)")
    t = traces[0].t
    idx = frame_indices(t, fps, speed)
    n = len(traces)
    fig = plt.figure(figsize=(6.4 * n, 6.6))
    gs = fig.add_gridspec(2, n, height_ratios=[2.2, 1.0])
    updates = []
    tan = math.tan(slope)
    dynamic = []  # artists redrawn every frame (animated: left out of the static background)
    for j, (tr, label) in enumerate(zip(traces, labels)):
        sk = skeleton(tr)
        ax = fig.add_subplot(gs[0, j])
        ax.set_aspect("equal")
        # the camera follows the pelvis: x relative to the pelvis, height above the ground under it,
        # so the axes stay fixed and the ground marks (every 25 cm) move past
        ax.set_xlim(-1.1, 1.1)
        ax.set_ylim(-0.25, 1.45)  # the top 0.3 m holds the time and phases
        gx = np.array([-1.2, 1.2])
        ax.fill_between(gx, gx * tan - 5.0, gx * tan, color="0.82", lw=0, zorder=0)
        ax.plot(gx, gx * tan, color="0.35", lw=1.2, zorder=1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("distance from the pelvis along x (m)")
        ax.set_ylabel("height above the ground\nbelow the pelvis (m)")
        marks, = ax.plot([], [], color="0.45", lw=0.9, zorder=1, animated=True)
        legs = []
        for leg, alpha in zip(sk["legs"], (1.0, 0.55)):  # the intact leg is the far one: lighter
            thigh, = ax.plot([], [], color="0.25", lw=4, alpha=alpha, solid_capstyle="round", zorder=3, animated=True)
            shank, = ax.plot([], [], lw=4, alpha=alpha, solid_capstyle="round", zorder=3, animated=True)
            knee, = ax.plot([], [], "o", ms=7, mec="k", alpha=alpha, zorder=4, animated=True)
            foot = plt.Circle((0, 0), FOOT_RADIUS, fc="none", ec="0.2", lw=1.2, alpha=alpha, zorder=4, animated=True)
            ax.add_patch(foot)
            legs.append((leg, thigh, shank, knee, foot))
        pelvis, = ax.plot([], [], "o", ms=10, color="k", zorder=5, animated=True)
        txt = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9, family="monospace",
                      bbox={"fc": "white", "alpha": 0.85, "lw": 0}, zorder=6, animated=True)

        kax = fig.add_subplot(gs[1, j])
        for leg, lw, alpha in zip(sk["legs"], (2.6, 1.2), (1.0, 0.7)):  # prosthetic thick, intact thin
            y, ph = leg["angle_deg"], leg["phase"]
            cuts = np.concatenate([[0], np.flatnonzero(np.diff(ph)) + 1, [len(ph)]])
            for a, b in zip(cuts[:-1], cuts[1:]):  # one line per stretch of constant phase
                kax.plot(tr.t[a:b + 1], y[a:b + 1], color=PHASE_LINE_COLOURS[ph[a]], lw=lw, alpha=alpha)
        ang = np.concatenate([leg["angle_deg"] for leg in sk["legs"]])
        ang = ang[np.isfinite(ang)]
        if ang.size:
            kax.set_ylim(ang.min() - 5, ang.max() + 5)
        kax.set_xlim(tr.t[0], tr.t[-1])
        kax.set_xlabel("time (s)")
        kax.set_ylabel("knee angle (deg,\nflexion negative)")
        kax.grid(alpha=0.3)
        cursor = kax.axvline(tr.t[0], color="crimson", lw=1.2, animated=True)
        dynamic += [marks] + [a for leg in legs for a in leg[1:]] + [pelvis, txt, cursor]

        def update(i, sk=sk, legs=legs, pelvis=pelvis, txt=txt, marks=marks, cursor=cursor, tr=tr):
            p = sk["pelvis"][i]
            px = p[0] if np.isfinite(p[0]) else 0.0
            base = PLATFORM_TOP + px * tan  # the ground height below the pelvis
            rel = lambda xy: (xy[0] - px, xy[1] - base)
            pelvis.set_data(*[[c] for c in rel(p)])
            parts = []
            for leg, thigh, shank, knee, foot in legs:
                k, f, e, ph = rel(leg["knee"][i]), rel(leg["foot"][i]), rel(leg["end"][i]), int(leg["phase"][i])
                colour = PHASE_LINE_COLOURS[ph]
                thigh.set_data([p[0] - px, k[0]], [p[1] - base, k[1]])
                shank.set_data([k[0], e[0]], [k[1], e[1]])
                shank.set_color(colour)
                knee.set_data([k[0]], [k[1]])
                knee.set_markerfacecolor(colour)
                foot.center = f
                parts.append(f"{leg['name'].split()[0]:10s} {PHASES[ph]}")
            m = np.arange(math.floor((px - 1.2) * 4), math.ceil((px + 1.2) * 4) + 1) / 4.0 - px
            mx = np.repeat(m, 3)
            my = np.column_stack([m * tan - 0.05, m * tan, np.full_like(m, np.nan)]).ravel()
            marks.set_data(mx, my)
            txt.set_text(f"t = {tr.t[i]:5.2f} s   pelvis x = {px:4.2f} m\n" + "\n".join(parts))
            cursor.set_xdata([tr.t[i], tr.t[i]])

        updates.append(update)
    handles = [Line2D([], [], color=c, lw=4, label=f"{p} phase") for c, p in zip(PHASE_LINE_COLOURS, PHASES)]
    handles += [Line2D([], [], color="0.3", lw=2.6, label="prosthetic (right) knee: thick line, near leg"),
                Line2D([], [], color="0.3", lw=1.2, alpha=0.7, label="intact (left) knee: thin line, far (light) leg")]
    fig.legend(handles=handles, loc="lower center", ncol=3 if n > 1 else 2, fontsize=8, frameon=False)
    fig.suptitle((title + "\n" if title else "") +
                 f"Stick figure drawn from the simulated trace, {speed:g}× real time;\n"
                 "each shank and knee coloured by that knee's FS-IC phase", fontsize=9)
    fig.tight_layout(rect=(0, 0.09 if n > 1 else 0.12, 1, 1))

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        if path.suffix.lower() == ".gif":
            from PIL import Image

            fig.set_dpi(dpi)
            canvas = fig.canvas
            canvas.draw()  # the static parts, once
            background = canvas.copy_from_bbox(fig.bbox)
            images = []
            for i in idx:
                canvas.restore_region(background)
                for u in updates:
                    u(int(i))
                for art in dynamic:
                    art.axes.draw_artist(art)
                w, h = canvas.get_width_height(physical=True)
                rgb = Image.frombuffer("RGBA", (w, h), bytes(canvas.buffer_rgba())).convert("RGB")
                # one palette, the first frame's (the legend holds every colour drawn later):
                # a median cut per frame took half the report's time
                images.append(rgb.quantize(colors=128, method=Image.Quantize.MEDIANCUT) if not images
                              else rgb.quantize(palette=images[0], dither=Image.Dither.NONE))
            import io as _io

            from hpcjax.io import atomic_write_bytes

            buf = _io.BytesIO()
            images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                           duration=int(round(1000 / fps)), loop=0)
            atomic_write_bytes(path, buf.getvalue())
        else:
            tmp = path.with_name(f".{path.name}.tmp{path.suffix}")
            writer = animation.FFMpegWriter(fps=fps)
            for art in dynamic:  # the writer draws the whole figure each frame
                art.set_animated(False)
            try:
                with writer.saving(fig, str(tmp), dpi):
                    for i in idx:
                        for u in updates:
                            u(int(i))
                        writer.grab_frame()
                os.replace(tmp, path)
            finally:
                if tmp.exists():
                    tmp.unlink()
    finally:
        plt.close(fig)
    return len(idx)


# ----------------------------------------------------------------------------- MuJoCo rendering


class NoOpenGL(ValueError):
    """No OpenGL backend could make a mujoco.Renderer here."""


def _renderer(model, height: int, width: int):
    """A mujoco.Renderer, or NoOpenGL naming the backend that failed. MUJOCO_GL must be set
    before mujoco is first imported (the `simulate` command sets it to egl when unset)."""
    import mujoco

    backend = os.environ.get("MUJOCO_GL", "(unset: glfw)")
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # mujoco.FatalError, ImportError of the GL bindings, RuntimeError of EGL/OSMesa
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        msg = msg if len(msg) <= 100 else msg[:97] + "..."
        raise NoOpenGL(f"--render needs an OpenGL backend and MUJOCO_GL={backend} gives none here ({msg}); "
                       "try MUJOCO_GL=egl or osmesa, or draw the walker with --animate gait.gif") from None


def render(path, trace, slope: float = 0.0, fps: float = 20.0, speed: float = 0.5, width: int = 640,
           height: int = 360, panels: int = 6, model_path=None) -> int:
    """models/walker.xml posed from the trace and drawn by mujoco.Renderer, the camera following
    the pelvis from the side: a .png (`panels` frames evenly over the run), a .gif
    (pillow) or an .mp4 (ffmpeg); a .png is a grid of `panels` frames, 3 per row. The platform is tilted by `slope` on the ramp. Returns the
    number of frames drawn."""
    import mujoco

    from hpcjax.sim.model import MODEL_PATH

    path = _check_path(path, RENDER_SUFFIXES, "rendering")
    trace = _np(trace)
    m = mujoco.MjModel.from_xml_path(str(model_path or MODEL_PATH))
    if slope:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "platform")
        m.geom_quat[gid] = [math.cos(-slope / 2), 0.0, math.sin(-slope / 2), 0.0]  # uphill in +x
    m.vis.global_.offwidth, m.vis.global_.offheight = max(width, 640), max(height, 480)
    m.vis.headlight.ambient[:] = [0.45, 0.45, 0.45]
    m.vis.headlight.diffuse[:] = [0.7, 0.7, 0.7]
    m.geom_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "platform")] = [0.55, 0.6, 0.65, 1.0]
    d = mujoco.MjData(m)
    if path.suffix.lower() == ".png":
        idx = np.linspace(0, len(trace.t) - 1, panels).round().astype(int)
    else:
        idx = frame_indices(trace.t, fps, speed)
    r = _renderer(m, height, width)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = 2.2, 90.0, -6.0
    frames = []
    try:
        for i in idx:
            q, hip = trace.q[i], trace.hip[i]
            d.qpos[:] = [q[0], q[1], hip[0], q[2], hip[1], q[3]]
            mujoco.mj_kinematics(m, d)
            cam.lookat[:] = [q[0], 0.0, PLATFORM_TOP + q[1] - 0.4]
            r.update_scene(d, camera=cam)
            frames.append(r.render().copy())
    finally:
        r.close()
    from PIL import Image, ImageDraw

    images = []
    for i, f in zip(idx, frames):
        im = Image.fromarray(f)
        ImageDraw.Draw(im).text((8, 8), f"t = {trace.t[i]:.2f} s", fill=(255, 255, 255))
        images.append(im)
    import io as _io

    from hpcjax.io import atomic_write_bytes

    buf = _io.BytesIO()
    suffix = path.suffix.lower()
    if suffix == ".png":
        cols = min(3, len(images))
        rows = -(-len(images) // cols)
        strip = Image.new("RGB", (width * cols, height * rows), (255, 255, 255))
        for k, im in enumerate(images):
            strip.paste(im, ((k % cols) * width, (k // cols) * height))
        strip.save(buf, format="PNG")
    elif suffix == ".gif":
        images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    else:
        from matplotlib import animation
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(width / 100, height / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.axis("off")
        shown = ax.imshow(np.asarray(images[0]))
        anim = animation.FuncAnimation(fig, lambda k: shown.set_data(np.asarray(images[k])), frames=len(images))
        tmp = path.with_name(f".{path.name}.tmp.mp4")
        try:
            anim.save(str(tmp), writer=animation.FFMpegWriter(fps=fps), dpi=100)
            os.replace(tmp, path)
        finally:
            plt.close(fig)
            if tmp.exists():
                tmp.unlink()
        return len(images)
    atomic_write_bytes(path, buf.getvalue())
    return len(images)
