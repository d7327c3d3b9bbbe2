"""One evaluation: 2.2 s of walking from the fixed initial state under one prosthetic
impedance, as a pure function of (task, impedance, human action, key) that vmaps.

Per 1 ms control tick: contact forces at the tick's state, both FS-IC phase machines,
the knee commands (held over the tick), then `substeps` linearly implicit steps.
"""
from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
from flax import struct

from hpcjax.control import fsic
from hpcjax.fields import FINITE, MAX_DURATION, MAX_LENGTH, MAX_SUBSTEPS, Choice, check_fields, count, field, upto
from hpcjax.gait import safety
from hpcjax.gait import features
from hpcjax.gait.features import KneeFeatures
from hpcjax.sim import dynamics
from hpcjax.sim.model import PLATFORM_TOP, Walker
from hpcjax.sim.tasks import Task

SENSOR_NOISE_DEG = 0.2 * 0.6351
INTEGRATORS = {"trapezoid": 0.5, "euler": 1.0}  # name -> theta of dynamics.advance
BACKENDS = ("auto", "analytic", "native", "mjx")
_WARNED_NO_COMPILER = []


def resolve_backend(name: str) -> str:
    """The simulator a SimConfig.backend runs: "auto" is "native" on the CPU where a C++
    compiler is found, else "analytic" (warning once, in one line, on a CPU without one)."""
    if name != "auto":
        if name not in BACKENDS:
            raise ValueError(f"unknown simulator backend {name!r}; choose one of {', '.join(BACKENDS)}")
        return name
    if jax.default_backend() != "cpu":
        return "analytic"
    from hpcjax.sim import native

    if native.available():
        return "native"
    if not _WARNED_NO_COMPILER:
        _WARNED_NO_COMPILER.append(True)
        warnings.warn(f"hpcjax: no C++ compiler ({native.compiler_name()!r} not on PATH), so the walk runs in XLA "
                      f"(backend 'analytic', about 3x slower): install g++ or set {native.COMPILER_ENV}",
                      RuntimeWarning, stacklevel=2)
    return "analytic"


@struct.dataclass
class SimConfig:
    """What shapes the compiled program (static) and the gait bookkeeping constants."""

    duration: float = field(2.2, doc="one evaluation's walk", check=upto(MAX_DURATION), unit="s", static=True)
    tick: float = field(1e-3, doc="control tick", check=upto(1.0), unit="s", static=True)
    substeps: int = field(1, doc="physics steps per control tick", check=count(MAX_SUBSTEPS), static=True)
    # "native": the closed form's tick generated as C++ (hpcjax.sim.codegen) and the walk run
    # as one CPU kernel per call (hpcjax.sim.native); needs a C++ compiler, CPU only.
    # "auto": native on the CPU where a C++ compiler is found (3x the closed form in XLA, the
    # same walks: docs/performance.md), else the closed form (on a GPU; on a CPU without a
    # compiler, with a one-line warning); `resolve_backend` says which
    backend: str = field("auto", doc="simulator: auto (native on a CPU with a C++ compiler, else analytic), the "
                         "closed form in XLA (analytic), the closed form as one native CPU kernel, or MuJoCo MJX "
                         "rigid-body terms", check=Choice(BACKENDS), static=True)
    # "trapezoid": linearly implicit trapezoidal step (theta = 1/2, second order); "euler": the
    # first-order linearly implicit Euler step of engine v1 (run it with substeps=2)
    integrator: str = field("trapezoid", doc="physics step: linearly implicit trapezoid or Euler (engine v1)",
                            check=Choice(tuple(INTEGRATORS)), static=True)
    # the gait's samples are duration x rate per walk
    feature_rate: float = field(300.0, doc="sampling rate of the gait features (the authors' recording rate)",
                                check=upto(1e5), unit="Hz", static=True)
    rules: fsic.Rules = field(fsic.Rules(), doc="thresholds of the FS-IC phase transitions")
    bounds: safety.Bounds = field(safety.Bounds(), doc="success band and failure bounds of a phase")
    ref_step: float = field(0.75, doc="reference step length lambda_o", check=upto(MAX_LENGTH), unit="m")
    human_gain: float = field(1.0 / 0.75, doc="hip swing amplitude change per metre of step-length offset",
                              check=FINITE, unit="1/m")
    # "prosthetic": the residual-limb hip, the authors' right-hip human actuator in
    # WalkerModel_RK_Torque_dual_ba_short.osim
    human_hips: str = field("prosthetic", doc="which hips the human's step-length channel drives",
                            check=Choice(("prosthetic", "both")), static=True)
    fall_height: float = field(0.6, doc="pelvis height above the platform top that counts as a fall",
                               check=upto(MAX_LENGTH, lo_open=False), unit="m")
    sensor_noise_deg: float = field(SENSOR_NOISE_DEG, doc="std of the sensor noise on the measured peak errors",
                                    check=upto(180.0, lo_open=False), unit="deg")

    @property
    def ticks(self) -> int:
        return int(round(self.duration / self.tick))


@struct.dataclass
class Trace:
    t: jnp.ndarray  # (N,)
    q: jnp.ndarray  # (N, 4) pelvis x, pelvis y (slider), knee_l, knee_r
    phase: jnp.ndarray  # (N, 2) int32 [left, right]
    hip: jnp.ndarray  # (N, 2) [left, right]
    foot_load: jnp.ndarray  # (N, 2) vertical foot contact force [left, right]
    # (N, 2) foot x relative to the pelvis [left, right] (`foot_x`), computed in the loop so that
    # XLA keeps it in memory: computed from q and hip inside the features program, its sines
    # were fused into, and recomputed by, each of the step rule's many reads of it
    foot: jnp.ndarray | None = None
    # s: the window the feature rules read (None: SimConfig.duration); a task with
    # cycle_window = 1 reads duration / time_scale, the same cycles as on level ground
    window: jnp.ndarray | None = None


@struct.dataclass
class Gait:
    """Features of one evaluation. Leg axis order everywhere: [prosthetic (right), intact (left)]."""

    prosthetic: KneeFeatures
    intact: KneeFeatures
    peak_err_deg: jnp.ndarray  # (4,) prosthetic minus intact peak, measured (noise included)
    duration_err: jnp.ndarray  # (4,)
    stance_err: jnp.ndarray  # prosthetic minus intact stance time, s
    step_err: jnp.ndarray  # prosthetic minus intact step length, m
    stance_si: jnp.ndarray  # (L - R)/(L + R)
    step_si: jnp.ndarray
    status: jnp.ndarray  # (4,) int32
    cost: jnp.ndarray  # (4,)
    valid: jnp.ndarray
    fell: jnp.ndarray
    finite: jnp.ndarray
    invalid_reason: jnp.ndarray  # int32: VALID, or why not (NONFINITE > FELL > INCOMPLETE > DEGENERATE)


# Gait.invalid_reason codes, the first that applies in this order.
VALID = 0
NONFINITE = 1  # the state went NaN/inf
FELL = 2  # pelvis below SimConfig.fall_height
INCOMPLETE = 3  # a transition list not 9-10 long, an empty peak window or a missing step peak
DEGENERATE = 4  # a phase of the analysed cycles shorter than features.MIN_PHASE_S
INVALID_REASONS = ("valid", "nonfinite", "fell", "incomplete", "degenerate_phase")


def human_amplitude(cfg: SimConfig, human_action):
    """Hip swing amplitudes [left, right]: the human's action v (desired step-length offset, m)
    scales the prosthetic-side (right) hip's swing by 1 + gain * v (or both hips' with
    human_hips="both"). On the prosthetic hip alone it moves the step-length asymmetry, which
    is what the human agent is there to correct; on both hips it moves both legs alike."""
    scaled = 1.0 + cfg.human_gain * human_action
    if cfg.human_hips == "both":
        return jnp.stack([scaled, scaled])
    if cfg.human_hips == "prosthetic":
        return jnp.stack([jnp.ones_like(scaled), scaled])
    raise ValueError(f"unknown human_hips {cfg.human_hips!r}; choose 'prosthetic' or 'both'")



def integrator_theta(name: str) -> float:
    if name not in INTEGRATORS:
        raise ValueError(f"unknown integrator {name!r}; choose one of {sorted(INTEGRATORS)}")
    return INTEGRATORS[name]


def _terms(backend: str, w: Walker, task: Task):
    if backend == "mjx":
        from hpcjax.sim import mjx_terms

        return mjx_terms.make(w, task)
    return None


def simulate(w: Walker, cfg: SimConfig, task: Task, impedance, human_action=0.0, intact=None,
             intact_swing=None) -> Trace:
    """Run the walker; impedance (12,) drives the prosthetic (right) knee, `intact` (12,) the
    intact (left) knee (None: the task's intact impedance, a human who does not adapt its knee:
    the target on level ground); `intact_swing` (a scalar, None: no change) scales the intact
    hip's swing by 1 + intact_swing again: the person's own step-length channel
    (hpcjax.env.person). A SimConfig value out of its field's range is refused (ValueError)."""
    check_fields(cfg, "SimConfig")  # at trace time: SimConfig(substeps=0) is named, not run
    intact = jnp.asarray(task.intact, jnp.float64) if intact is None else jnp.asarray(intact, jnp.float64)
    imp = jnp.stack([intact, jnp.asarray(impedance, jnp.float64)])  # [left, right]
    amp = human_amplitude(cfg, jnp.asarray(human_action, jnp.float64))
    if intact_swing is not None:  # a static choice: the programs without the person are unchanged
        amp = amp * jnp.stack([1.0 + jnp.asarray(intact_swing, jnp.float64), jnp.ones(())])
    backend = resolve_backend(cfg.backend)
    terms = _terms(backend, w, task)
    h = cfg.tick / cfg.substeps
    knees0 = fsic.KneeState(
        phase=jnp.array([fsic.SWF, fsic.STF], jnp.int32), rate_avg=jnp.zeros(2)
    )

    ns = jnp.arange(cfg.ticks)
    t = ns * cfg.tick
    hip_frame = task.slope * task.hip_frame  # the step rule measures the legs about the slope normal
    paths = dynamics.hip_path(w, task, t[:, None] + h * jnp.arange(cfg.substeps))  # (ticks, substeps, 3, 2)
    q0, v0 = dynamics.initial_state(w, task)
    params = (w, cfg, task, imp, amp, hip_frame)
    if backend == "native":  # the same tick, generated as C++ and run as one kernel per walk
        from hpcjax.sim import native

        # the model and configuration are compiled in; the task, impedances and amplitudes are
        # the kernel's inputs (traced or not), so one kernel serves every task
        step = lambda k, p, carry, path: _tick(*k, *p, None, carry, path)
        _, (qs, phases, loads, feet) = native.scan(step, (w, cfg), params[2:], (q0, v0, knees0), paths)
    else:
        step = lambda carry, path: _tick(*params, terms, carry, path)
        _, (qs, phases, loads, feet) = jax.lax.scan(step, (q0, v0, knees0), paths)
    hip = dynamics.scale_hips(w, task, paths[:, 0], amp)[0]
    window = cfg.duration / jnp.where(task.cycle_window > 0.5, task.time_scale, 1.0)
    return Trace(t=t, q=qs, phase=phases, hip=hip, foot_load=loads, foot=feet, window=window)


def _tick(w: Walker, cfg: SimConfig, task: Task, imp, amp, hip_frame, terms, carry, path):
    """One control tick: contact forces at the tick's state, both phase machines, the knee
    commands (held over the tick), then cfg.substeps physics steps; ys: the tick's state,
    phases, foot loads and foot x."""
    q, v, knees = carry
    h = cfg.tick / cfg.substeps
    theta = integrator_theta(cfg.integrator)
    hip = lambda s: dynamics.scale_hips(w, task, path[s], amp)
    hip0 = hip(0)
    mass, force, jac, load = dynamics.linearise(w, task, q, v, hip0, terms)
    knees = jax.vmap(lambda s, qq, qd, own, other: fsic.next_phase(cfg.rules, s, qq, qd, own, other))(
        knees, q[2:], v[2:], load, load[::-1]
    )
    c = jax.vmap(fsic.command)(imp, knees.phase, q[2:], v[2:])
    torque = -w.gear * c
    q1, v1 = dynamics.advance(q, v, mass, force, jac, torque, h, theta)
    for s in range(1, cfg.substeps):
        m2, f2, j2, _ = dynamics.linearise(w, task, q1, v1, hip(s), terms)
        q1, v1 = dynamics.advance(q1, v1, m2, f2, j2, torque, h, theta)
    return (q1, v1, knees), (q, knees.phase, load, _foot(hip0[0] - hip_frame, q[2:]))


def _foot(hip, knee):
    """Foot x relative to the pelvis from hip and knee angles (the authors' unit-leg rule);
    with the hips in the slope frame, hip is measured about the slope normal and x runs along
    the slope."""
    return 0.5 * (jnp.sin(hip) + jnp.sin(hip + knee))


def foot_x(trace: Trace):
    """(N, 2) foot x relative to the pelvis [left, right], per tick."""
    return trace.foot if trace.foot is not None else _foot(trace.hip, trace.q[:, 2:])


def gait_features(cfg: SimConfig, trace: Trace, key=None, min_phase: float = features.MIN_PHASE_S) -> Gait:
    """Features by the authors' rules (`hpcjax.gait.features`) on the angles sampled at
    cfg.feature_rate over [0, cfg.duration] (661 samples at 300 Hz; the sample at t = duration,
    one tick past the trace's last state, holds that state); a phase shorter than min_phase (s)
    makes the gait invalid (reason DEGENERATE). A key adds the sensor noise (`sensor_noise`) to
    the noise-free features (`clean_features`)."""
    g = clean_features(cfg, trace, min_phase)
    return g if key is None else sensor_noise(cfg, g, key)


def clean_features(cfg: SimConfig, trace: Trace, min_phase: float = features.MIN_PHASE_S) -> Gait:
    """gait_features without sensor noise: a function of the walk alone, so a trial that keeps
    its impedance and human action (a converged trial) keeps its clean features."""
    n = features.sample_count(cfg.duration, cfg.feature_rate)
    window = cfg.duration if trace.window is None else trace.window
    ts = jnp.linspace(0.0, window, n)
    sample = lambda x: jnp.interp(ts, trace.t, x)
    knee_l, knee_r = sample(trace.q[:, 2]), sample(trace.q[:, 3])
    feet = foot_x(trace)
    step_l, step_r, step_ok = features.step_lengths(sample(feet[:, 0]), sample(feet[:, 1]))
    inside = trace.t <= window + 0.5 * cfg.tick
    tr_r, len_r = features.transition_list(trace.phase[:, 1], cfg.tick, inside=inside)
    tr_l, len_l = features.transition_list(trace.phase[:, 0], cfg.tick, inside=inside)
    pros = features.knee_features(knee_r, tr_r, len_r, window, "prosthetic", min_phase)
    intact = features.knee_features(knee_l, tr_l, len_l, window, "intact", min_phase)
    pros = pros.replace(step=step_r)
    intact = intact.replace(step=step_l)
    dp = jnp.degrees(pros.peak - intact.peak)
    dd = pros.duration - intact.duration
    finite = jnp.all(jnp.isfinite(trace.q))
    fell = jnp.min(jnp.where(jnp.isfinite(trace.q[:, 1]), trace.q[:, 1], -jnp.inf)) < cfg.fall_height
    complete = pros.complete & intact.complete & step_ok
    degenerate = pros.degenerate | intact.degenerate
    reason = jnp.select(
        [~finite, fell, ~complete, degenerate], [NONFINITE, FELL, INCOMPLETE, DEGENERATE], VALID
    ).astype(jnp.int32)
    valid = reason == VALID
    return _judged(cfg, Gait(
        prosthetic=pros,
        intact=intact,
        peak_err_deg=dp,
        duration_err=dd,
        stance_err=pros.stance - intact.stance,
        step_err=pros.step - intact.step,
        stance_si=(intact.stance - pros.stance) / (intact.stance + pros.stance),
        step_si=(intact.step - pros.step) / (intact.step + pros.step),
        status=jnp.zeros(4, jnp.int32),
        cost=jnp.zeros(4),
        valid=valid,
        fell=fell,
        finite=finite,
        invalid_reason=reason,
    ))


def _judged(cfg: SimConfig, g: Gait) -> Gait:
    """The per-phase status and cost of the measured peak and duration errors."""
    st = jnp.where(g.valid, safety.status(cfg.bounds, g.peak_err_deg, g.duration_err), -1)
    cost = jnp.where(g.valid, safety.phase_cost(cfg.bounds, g.peak_err_deg, g.duration_err), 1.0)
    return g.replace(status=st, cost=cost)


def sensor_noise(cfg: SimConfig, clean: Gait, key) -> Gait:
    """The measured gait: the reference's sensor noise (cfg.sensor_noise_deg, drawn from key)
    added to the clean peak errors, and the status and cost judged again.

    The sum is rounded once, (clean) + (noise), each operand rounded on its own, whatever
    program it is compiled into. XLA on CPU contracts a multiply feeding an add into one fused
    multiply-add where it can, and here both operands are products (degrees(peak_p - peak_i)
    and sigma * normal): which one it fuses depends on the program around it, so a walk and
    a frozen trial's replay of its kept gait (hpcjax.train.trial) would round differently
    (`safety.rounded_sum` hides the products from the add)."""
    n = jax.random.normal(key, (4,), clean.peak_err_deg.dtype)
    return _judged(cfg, clean.replace(peak_err_deg=safety.rounded_sum(clean.peak_err_deg, cfg.sensor_noise_deg * n)))


def gait_shape(cfg: SimConfig) -> Gait:
    """The shapes and dtypes of one Gait (jax.ShapeDtypeStruct leaves)."""
    n = cfg.ticks
    f = lambda *s, dt=jnp.float64: jax.ShapeDtypeStruct(s, dt)
    trace = Trace(t=f(n), q=f(n, 4), phase=f(n, 2, dt=jnp.int32), hip=f(n, 2), foot_load=f(n, 2))
    return jax.eval_shape(lambda tr: clean_features(cfg, tr), trace)


def evaluate(w: Walker, cfg: SimConfig, task: Task, impedance, human_action=0.0, key=None, intact=None) -> Gait:
    """Task, 12 impedance values, human action, a PRNG key and the intact knee's impedance
    (None: the target) -> gait features. A key adds the reference's sensor noise to the
    measured peak errors; key=None measures without noise."""
    return gait_features(cfg, simulate(w, cfg, task, impedance, human_action, intact), key)

