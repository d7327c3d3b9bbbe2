"""The `hpcjax` command: simulate, train, report, reproduce, sweep."""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import traceback
from pathlib import Path

HUMAN_ACTION_LIMIT = 0.25  # m: beyond this the hip-amplitude mapping leaves its tested range
MAX_FRAMES = 10_000  # of --animate/--render: every frame is drawn and held in memory


class UsageError(ValueError):
    pass


def _number(text: str, what: str) -> float:
    from hpcjax import fields

    try:
        return fields.number(text, what)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _simulate(args) -> int:
    import os

    if args.render:  # the GL backend is chosen when mujoco is first imported
        os.environ.setdefault("MUJOCO_GL", "egl")
    from hpcjax import io
    from hpcjax.report import animate
    from hpcjax.sim import tasks
    from hpcjax.train.config import metadata

    # everything is checked before anything is compiled or written
    if args.row is not None and (args.impedance in ("target", "intact") or not (args.impedance.endswith(".csv")
                                                                                or Path(args.impedance).is_file())):
        raise UsageError(f"--row {args.row}: applies only to an impedance CSV file, not --impedance {args.impedance}")
    task = tasks.get(args.task)
    imp = io.parse_impedance(args.impedance, args.row) if args.impedance != "intact" else task.intact.copy()
    v = _number(args.human_action, "--human-action")
    if abs(v) > HUMAN_ACTION_LIMIT:
        raise UsageError(f"--human-action {args.human_action}: must be within ±{HUMAN_ACTION_LIMIT} m")
    substeps = metadata()["sim.substeps"]["check"]
    if not substeps.ok(args.substeps):
        raise UsageError(f"--substeps {args.substeps}: must be {substeps.text()} (physics steps per 1 ms tick)")
    for path, what in ((args.trace_csv, "--trace-csv"), (args.plot, "--plot"), (args.animate, "--animate"),
                       (args.render, "--render")):
        if path:
            io.check_writable(path, what)
    if not (math.isfinite(args.fps) and args.fps > 0 and math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--fps {args.fps} and --speed {args.speed} must be positive")
    frames = 2.2 / args.speed * args.fps  # an evaluation's 2.2 s walk, played at --speed
    if (args.animate or args.render) and frames > MAX_FRAMES:
        raise UsageError(f"--fps {args.fps} --speed {args.speed}: {frames:.3g} frames, more than {MAX_FRAMES}")
    if args.animate:  # file names checked before anything is computed
        animate._check_path(args.animate, animate.ANIMATION_SUFFIXES, "--animate")
    if args.render:
        animate._check_path(args.render, animate.RENDER_SUFFIXES, "--render")

    import jax
    import numpy as np

    from hpcjax.control import fsic
    from hpcjax.report import gait as gait_report
    from hpcjax.env import rollout
    from hpcjax.sim import model

    w = model.load()
    cfg = rollout.SimConfig(substeps=args.substeps, backend=args.backend, integrator=args.integrator)
    trace = jax.jit(lambda i, a: rollout.simulate(w, cfg, task, i, a))(imp, v)
    g = jax.jit(lambda tr: rollout.gait_features(cfg, tr))(trace)
    walk = jax.jit(lambda tr, g: gait_report.walk_measures(w, task, tr, g))(trace, g)
    trace, g = jax.tree.map(np.asarray, (trace, g))
    d = gait_report.gait_dict(g)
    d.update(gait_report.walk_dict(*jax.tree.map(np.asarray, walk), valid=d["valid"]))
    d["task"] = args.task
    d["intact_impedance"] = dict(zip(fsic.COLUMNS, map(float, task.intact)))
    d["human_action_m"] = v
    d["impedance"] = dict(zip(fsic.COLUMNS, map(float, imp)))
    if args.json:  # the answer first: a file that fails to write afterwards does not lose it
        print(json.dumps(d, indent=2), flush=True)
    else:
        print(simulate_text(d, args.task), flush=True)
    if args.trace_csv:
        gait_report.write_trace_csv(args.trace_csv, trace)
    if args.plot:
        gait_report.plot_knees(args.plot, trace, g, title=f"Knee angles over one 2.2 s evaluation: task {args.task}")
    what = f"task {args.task}, impedance {args.impedance}" + (f" row {args.row}" if args.row is not None else "") + \
        (f", human action {v:+.3f} m" if v else "")
    if args.animate:
        n = animate.animate(args.animate, [trace], [what], slope=float(task.slope), fps=args.fps, speed=args.speed,
                            title=f"hpcjax simulate: one 2.2 s evaluation ({'valid gait' if d['valid'] else 'no valid gait: ' + d['invalid_reason']})")
        print(f"wrote {args.animate} ({n} frames)", file=sys.stderr)
    if args.render:
        n = animate.render(args.render, trace, slope=float(task.slope), fps=args.fps, speed=args.speed)
        print(f"wrote {args.render} ({n} frames)", file=sys.stderr)
    return 0


def simulate_text(d: dict, task: str) -> str:
    """`hpcjax simulate`'s table: every number with its unit, rounded to what the simulator
    resolves (angles 0.01°, times 1 ms, lengths 1 mm, fractions 0.001); "—" where the gait has
    no value (an invalid gait: `invalid_reason`)."""
    def fmt(x, f, unit=""):  # "—" takes the width of the number it stands for
        return format("—", f">{f.split('.')[0] or 0}") if x is None else format(x, f) + unit

    legs = ("prosthetic", "intact")
    head = f"valid gait: {'yes' if d['valid'] else 'no (' + d['invalid_reason'] + ')'}   task: {task}   " \
           f"human action: {d['human_action_m'] * 1000:+.1f} mm"
    lines = [head, f"{'phase':6s} {'prosthetic peak':>16s} {'intact peak':>12s} {'duration P':>11s} {'duration I':>11s}"
                   f" {'status':>7s}",
             f"{'':6s} {'(deg)':>16s} {'(deg)':>12s} {'(of cycle)':>11s} {'(of cycle)':>11s} {'':>7s}"]
    words = {1: "band", 0: "off", -1: "fail"}
    for ph in d["status"]:
        p, i = d["prosthetic"][ph], d["intact"][ph]
        lines.append(f"{ph:6s} {fmt(p['peak_deg'], '16.2f')} {fmt(i['peak_deg'], '12.2f')} "
                     f"{fmt(p['duration_frac'], '11.3f')} {fmt(i['duration_frac'], '11.3f')} {words[d['status'][ph]]:>7s}")
    lines.append("status: band = in the band, off = outside it, fail = beyond the failure bound")
    def row(name, key, unit):
        def value(x):
            return " to ".join(fmt(y, ".3f", unit) for y in x) if isinstance(x, list) else fmt(x, ".3f", unit)
        return f"{name:15s}" + "   ".join(f"{leg} {value(d[key][leg])}" for leg in legs)

    lines += [row("analysed cycle", "heel_strikes_s", " s"), row("stance time", "stance_time_s", " s"),
              row("step length", "step_length_m", " m"),
              f"{'walking speed':15s}{fmt(d['walk']['speed_along_surface_m_s'], '.3f', ' m/s')} along the surface"]
    return "\n".join(lines)


class _Version(argparse.Action):
    """--version: the versions as provenance.version_text() lays them out (one per line)."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        from hpcjax import provenance

        print(provenance.version_text())
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """A flag error is one line, `hpcjax CMD: error: ...` (exit code 2), no usage block."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Commands(argparse._SubParsersAction):
    """The sub-commands, each listed (name and one-line help) at once but given its flags only
    when it is chosen: the flags' help and choices come from the modules that use JAX (learners,
    tasks, protocols), which `hpcjax --help`, `--version` and the other commands do not need.
    JAX is configured (hpcjax.configure) before a command's flags are added."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._fill = {}  # command not yet given its flags -> the add_commands that adds them

    def declare(self, commands: dict, add_commands) -> None:
        """List `commands` ({name: help}); add_commands(self) adds their flags when one is chosen."""
        for name, text in commands.items():
            self._fill[name] = add_commands
            super().add_parser(name, help=text)

    def add_parser(self, name, **kw):
        """Inside add_commands: the declared parser of `name`, given its formatter and description."""
        if name not in self._fill:
            return super().add_parser(name, **kw)
        parser = self._name_parser_map[name]
        kw.pop("help", None)  # the declared one
        for key, value in kw.items():
            setattr(parser, key, value)
        return parser

    def fill(self, name: str) -> argparse.ArgumentParser:
        """The parser of command `name` with its flags (and those of its module's other commands)."""
        add = self._fill.get(name)
        if add is not None:
            import hpcjax

            hpcjax.configure()  # float64 and the compilation cache before the command's modules import
            add(self)
            for other in [n for n, a in self._fill.items() if a is add]:
                del self._fill[other]
        return self._name_parser_map[name]

    def __call__(self, parser, namespace, values, option_string=None):
        if values and values[0] in self._fill:
            self.fill(values[0])
        super().__call__(parser, namespace, values, option_string)


# the commands of this module, {name: help}; cli_train, cli_reproduce and cli_sweep hold theirs
COMMANDS = {"simulate": "one 2.2 s evaluation of an impedance"}


def build_parser() -> argparse.ArgumentParser:
    """The `hpcjax` parser; building it imports no JAX (see _Commands)."""
    from hpcjax import cli_reproduce, cli_sweep, cli_tasks, cli_train

    p = _Parser(prog="hpcjax", description=__doc__)
    p.add_argument("--version", action=_Version, help="print the versions of hpcjax and the packages it runs on, and exit")
    sub = p.add_subparsers(dest="command", required=True, action=_Commands)
    for module, add in ((sys.modules[__name__], _add_simulate), (cli_train, cli_train.add_commands),
                        (cli_reproduce, cli_reproduce.add_commands), (cli_sweep, cli_sweep.add_commands),
                        (cli_tasks, cli_tasks.add_commands)):
        sub.declare(module.COMMANDS, add)
    return p


def _add_simulate(sub) -> None:
    from hpcjax.cli_train import Help, integer, lazy, number, task_names

    s = sub.add_parser("simulate", help=COMMANDS["simulate"], formatter_class=Help)
    s.add_argument("--impedance", default="target", help="'target', 'intact' (the task's intact knee: both knees alike), "
                   "12 comma-separated numbers, or a CSV file (with --row)")
    s.add_argument("--row", type=integer, default=None, help="row of the impedance CSV (default 0)")
    lazy(s.add_argument("--task", default="level", help="walking task: {}"), task_names)  # the registry's, at help time
    s.add_argument("--human-action", default="0.0", help="desired step-length offset v in metres")
    s.add_argument("--json", action="store_true", help="print the features as JSON")
    s.add_argument("--trace-csv", help="write time, knees, hips and pelvis x/y to this CSV")
    s.add_argument("--plot", help="write a knee-profile PNG with the phases shaded")
    s.add_argument("--animate", metavar="F.gif", help="write a stick-figure animation of the walker (matplotlib; .gif, or .mp4 with ffmpeg)")
    s.add_argument("--render", metavar="F.png|F.gif|F.mp4",
                   help="render models/walker.xml with mujoco.Renderer (needs OpenGL, MUJOCO_GL=egl by default); "
                        ".png: 6 frames evenly over the run, 3 per row")
    s.add_argument("--fps", type=number, default=20.0, help="frames per second of --animate/--render (default 20)")
    s.add_argument("--speed", type=number, default=0.5,
                   help="simulated seconds per second of --animate/--render (default 0.5: half speed)")
    s.add_argument("--substeps", type=integer, default=1, help="physics steps per 1 ms control tick")
    s.add_argument("--integrator", default="trapezoid", choices=["trapezoid", "euler"],
                   help="physics step: linearly implicit trapezoid (2nd order) or engine v1's Euler (1st order, use --substeps 2)")
    s.add_argument("--backend", default="auto", choices=["auto", "analytic", "native", "mjx"],
                   help="simulator: auto (native on a CPU with a C++ compiler, else analytic; the default), the "
                        "closed form in XLA, the closed form as one native CPU kernel, or MJX rigid-body terms")
    s.set_defaults(run=_simulate)


# options whose value may begin with "-" (a negative first impedance number, a negative human
# action in exponent form): argparse would read "--impedance -2.2,0.11,..." as two options
_SIGNED = ("--impedance", "--human-action")
_NUMBERS = re.compile(r"^-[0-9.][0-9eE.,+\-\s]*$")
# what to do after Ctrl-C, per command
_AFTER_INTERRUPT = {"train": "resume with --resume", "sweep": "resume with --resume",
                    "reproduce": "run the same command again to resume"}


def _join_signed(argv: list) -> list:
    out, i = [], 0
    while i < len(argv):
        if argv[i] in _SIGNED and i + 1 < len(argv) and _NUMBERS.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings as one line each (no source line): `hpcjax: warning: ...`."""
    print(f"hpcjax: warning: {message}", file=file or sys.stderr, flush=True)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised in the main thread like Ctrl-C's KeyboardInterrupt, so a run
    stops where Ctrl-C would (between atomic writes: the folder resumes) and exits 128 + signal."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _unsafe(frame) -> bool:
    """Whether `frame` runs where an exception would not end the command in one line: a
    garbage-collection callback (JAX's, XLA's) or a __del__, where Python prints it ("Exception
    ignored in ...") and carries on, so a Ctrl-C raised there would be lost; or an import, where
    a C extension that fails to initialise prints it and raises an ImportError instead."""
    import gc

    codes = {getattr(cb, "__code__", None) for cb in gc.callbacks}
    while frame is not None:
        code = frame.f_code
        if code in codes or code.co_name == "__del__" or code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def _stop_handler(received: list):
    """The handler of SIGINT, SIGTERM and SIGHUP while a command runs: the signal is recorded (so
    that whatever it interrupts, an import, a compilation, ends as the signal: main) and raised
    in the main thread, KeyboardInterrupt for SIGINT, Terminated for the others; inside a
    finaliser or an import (_unsafe) it is delivered again once that has returned (checked every
    10 ms), never swallowed."""
    import _thread
    import signal
    import threading

    def handler(signum, frame):
        if signum not in received:
            received.append(signum)
        if _unsafe(frame):  # this handler again in 10 ms (from a timer thread: no recursion here)
            threading.Timer(0.01, _thread.interrupt_main, (signum,)).start()
            return
        raise KeyboardInterrupt if signum == signal.SIGINT else Terminated(signum)

    return handler


def _signal_handlers(received: list) -> dict:
    """SIGINT, SIGTERM and SIGHUP stop the command with one line (main); {signal: previous
    handler}. A signal inherited as ignored stays ignored (nohup; SIGINT of a script's
    background job, which the shell ignores so that Ctrl-C stops only the foreground): that is
    the caller's choice, and SIGTERM still stops such a job cleanly."""
    import signal
    import threading

    import hpcjax

    if threading.current_thread() is not threading.main_thread():
        return {}
    old, handler = {}, _stop_handler(received)
    for sig, default in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, signal.SIG_DFL),
                         (signal.SIGHUP, signal.SIG_DFL)):
        if signal.getsignal(sig) in (default, hpcjax._stop_at_start):  # the latter: hpcjax._guard_start's
            old[sig] = signal.signal(sig, handler)
    return old


def _after_stop() -> None:
    """Once a signal stopped the command: threads still at work (orbax's writers) end without
    printing their tracebacks (absl's log, threading.excepthook; "cannot schedule new futures
    after interpreter shutdown"): the one line has been printed."""
    import logging
    import threading

    logging.getLogger("absl").setLevel(logging.CRITICAL + 1)
    threading.excepthook = lambda args: None


def _exit_quietly(signum, frame):
    """After the command of a process (main(argv=None)) has ended: a signal during the
    interpreter's shutdown exits at once with its code, and no traceback."""
    import signal

    os.write(2, f"hpcjax: {'interrupted' if signum == signal.SIGINT else 'stopped by ' + _signal_name(signum)}\n"
             .encode())
    os._exit(128 + signum)


def main(argv=None) -> int:
    """The command line. Every input or environment problem ends in one line on stderr and exit
    code 2 (an OSError: "cannot write PATH: reason"); a signal, from the first line of main to its
    end (JAX's import and compilations included), in one line and 128 + signal (Ctrl-C: 130);
    HPCJAX_DEBUG=1 also prints the traceback. Anything else is a bug and raises."""
    import signal
    import warnings

    received: list = []
    handlers = _signal_handlers(received)  # first: from here on a signal ends the command in one line
    process = argv is None  # the process is the command (python -m hpcjax, the console script)
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get("HPCJAX_DEBUG", "") not in ("", "0")
    name, shown, voice, started = "hpcjax", warnings.showwarning, None, False
    try:
        first = next((a for a in argv if not a.startswith("-")), "")
        name = f"hpcjax {first}" if re.fullmatch(r"[a-z][a-z-]*", first) else "hpcjax"  # the command, once parsed
        from hpcjax import provenance

        import hpcjax

        try:
            hpcjax.use_host_devices()  # one JAX device per core, before JAX starts (HPCJAX_HOST_DEVICES overrides)
        except ValueError as e:
            print(f"hpcjax: error: {e}", file=sys.stderr, flush=True)
            return 2
        # parsing imports JAX only for the chosen command, and configures it first (_Commands.fill):
        # `hpcjax --help` and `--version` start no JAX
        parser = build_parser()
        try:
            args = parser.parse_args(_join_signed(argv))
        except SystemExit as e:  # --help, --version, a flag error (one line, printed)
            if received:
                raise KeyboardInterrupt from None
            return e.code if isinstance(e.code, int) else 2
        name = f"hpcjax {args.command}"
        if not debug:
            warnings.showwarning = _one_line_warning
        from hpcjax import io

        voice = io.WORDS.set(io.CLI_WORDS)  # refusals name the flags (--resume, --out), not the API's arguments
        started = True
        code = args.run(args)
        if received:  # a signal Python swallowed (a finaliser's exception is printed and dropped) still stops
            raise KeyboardInterrupt
        return code
    except BaseException as e:
        if isinstance(e, (KeyboardInterrupt, SystemExit)) or received:
            if isinstance(e, SystemExit) and not received:
                raise
            # a signal: whatever it interrupted (an import, a compilation, a write) ends as the signal
            signum = e.signum if isinstance(e, Terminated) else received[0] if received else signal.SIGINT
            if debug:
                traceback.print_exc()
            _after_stop()
            after = _AFTER_INTERRUPT.get(name.split()[-1]) if started else None
            how = "interrupted" if signum == signal.SIGINT else f"stopped by {_signal_name(signum)}"
            print(f"{name}: {how}" + (f"; {after}" if after else ""), file=sys.stderr, flush=True)
            return 128 + signum
        if isinstance(e, (ValueError, provenance.MJXVersionError)):
            if debug:
                traceback.print_exc()
            print(f"{name}: error: {e}", file=sys.stderr, flush=True)
            return 2
        if isinstance(e, OSError):
            if debug:
                traceback.print_exc()
            where = e.filename if e.filename is not None else "output"
            print(f"{name}: error: cannot write {where}: {e.strerror or e}", file=sys.stderr, flush=True)
            return 2
        raise
    finally:
        if voice is not None:
            from hpcjax import io

            io.WORDS.reset(voice)
        warnings.showwarning = shown
        for sig, h in handlers.items():  # a process: a signal while the interpreter shuts down exits at once
            signal.signal(sig, _exit_quietly if process else h)


def _signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


if __name__ == "__main__":
    sys.exit(main())
