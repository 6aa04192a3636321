"""The closed loop generated from the shared equations: plant, contact and controller, per sample.

:func:`closed_loop_function` is, for one controller (which actuators it drives is structural),
``S`` control samples of ``M`` RK4 steps each::

    F(x0[n_x], pid0[3], samples[3 x S], steps[4 x M*S], p[n_p], q[n_q])
        -> (X[n_x x M*S], U[3 x S], x_end[n_x], pid_end[3])

* ``x0``: coupled state (:data:`~dropfoot.model.codegen.STATE_NAMES`); ``pid0``: PID integral,
  previous error, whether there is one (:func:`~dropfoot.control.pid.pid_update`);
* ``samples``: one column per control sample, rows :data:`SAMPLE_ROWS`: ``active`` (0: padding,
  the PID state is kept), the sample's ``cycle_time`` and ``theta_ref``. The sample's commands
  are :func:`dropfoot.control.laws.law_sample` at the state reached there, held over its steps;
* ``steps``: ``M`` columns per sample, rows :data:`~dropfoot.model.codegen.STEP_ROWS`: one
  classic RK4 step (:func:`dropfoot.model.codegen.step_function`) of length ``h`` (0: padding,
  skipped by a short-circuiting ``if_else``), the contact reference ``θ_ref`` at the step start
  and its slope, and ``stance`` (1: the contact law acts, 0: swing);
* ``p``: plant and contact parameters (:func:`~dropfoot.model.codegen.parameter_vector`);
  ``q``: the controller's parameters (:func:`controller_vector`);
* ``X``: the state after each step; ``U``: each sample's commands (pulse width [us], inflate and
  exhaust duty); ``x_end``, ``pid_end``: where the next call starts.

The gait reference, its slope and the stance flag are pure functions of time, so the driver
(:mod:`dropfoot.sim.compiled`) tabulates them and splits the time axis at the events so that no
event lies inside a step. Every parameter is an input: one build per controller and table shape
serves every patient, setting and population member.
"""
from __future__ import annotations

import ctypes
import os
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from dropfoot.control.laws import CONTROLLER_LAWS, law_sample
from dropfoot.model import codegen
from dropfoot.model.codegen import (
    COMMANDS,
    PARAMETER_NAMES,
    STATE_NAMES,
    STEP_ROWS,
    cache_dir,
    generate_source,
    source_key,
    step_function,
)
from dropfoot.model.parameters import CONTROLLERS

__all__ = ["SAMPLE_ROWS", "PID_STATE", "controller_parameter_names", "controller_vector",
           "closed_loop_function", "native_source", "NativeLoop", "EvaluatorLoop",
           "compiled_closed_loop", "clear_caches"]

SAMPLE_ROWS: tuple[str, ...] = ("active", "cycle_time", "theta_ref")
"""Rows of the sample table."""
PID_STATE: tuple[str, ...] = ("integral", "previous_error", "has_previous")
"""The PID state carried between samples and calls."""

_COMPILED_CONTROLLERS = tuple(CONTROLLER_LAWS)


def controller_parameter_names(controller: str) -> tuple[str, ...]:
    """Order of the controller input ``q``: the controller's parameter table."""
    return tuple(par.name for par in CONTROLLERS[controller])


def controller_vector(controller: str, p: Any) -> np.ndarray:
    """The controller input ``q`` from the controller's parameter namespace."""
    return np.asarray([getattr(p, name) for name in controller_parameter_names(controller)],
                      dtype=float)


def _law_function(controller: str, name: str | None = None) -> Any:
    """SX Function ``(theta, pid, sample, q) -> (u, pid_next)``: one sample of the law (a
    padding sample, ``active`` = 0, keeps the PID state)."""
    import casadi as ca

    from dropfoot.model.backend import casadi_ops

    names = controller_parameter_names(controller)
    theta = ca.SX.sym("theta")
    pid = ca.SX.sym("pid", len(PID_STATE))
    sample = ca.SX.sym("sample", len(SAMPLE_ROWS))
    q = ca.SX.sym("q", len(names))
    p = SimpleNamespace(**{name: q[i] for i, name in enumerate(names)})
    active, cycle_time, theta_ref = (sample[i] for i in range(len(SAMPLE_ROWS)))
    commands, next_pid = law_sample(CONTROLLER_LAWS[controller], p,
                                    (pid[0], pid[1], pid[2]), theta, theta_ref, cycle_time,
                                    p.sample_period, casadi_ops())
    kept = [ca.if_else(active, new, old) for new, old in zip(next_pid, (pid[0], pid[1], pid[2]))]
    return ca.Function(name or f"dropfoot_law_{controller}", [theta, pid, sample, q],
                       [ca.vertcat(*commands), ca.vertcat(*kept)],
                       ["theta", "pid", "sample", "q"], ["u", "pid_next"])


def closed_loop_function(controller: str, steps_per_sample: int, samples: int) -> Any:
    """The casadi Function ``F`` of the module doc for ``controller``."""
    import casadi as ca

    if controller not in _COMPILED_CONTROLLERS:
        raise ValueError(f"no compiled law for controller '{controller}': allowed "
                         f"{', '.join(_COMPILED_CONTROLLERS)}")
    if steps_per_sample < 1 or samples < 1:
        raise ValueError(f"steps_per_sample and samples must be >= 1, got {steps_per_sample}, "
                         f"{samples}")
    n_x, n_p = len(STATE_NAMES), len(PARAMETER_NAMES)
    n_q = len(controller_parameter_names(controller))
    step, law = step_function(), _law_function(controller)
    ankle = STATE_NAMES.index("ankle.theta")

    # one step, skipped (not integrated) when h = 0: a short-circuiting if_else
    x, u = ca.MX.sym("x", n_x), ca.MX.sym("u", COMMANDS)
    col, p = ca.MX.sym("step", len(STEP_ROWS)), ca.MX.sym("p", n_p)
    guarded = ca.Function("dropfoot_guarded_step", [x, u, col, p],
                          [ca.if_else(col[0] > 0, step(x, u, col, p), x, True)])
    steps = guarded.mapaccum("dropfoot_steps", steps_per_sample)  # x fed back; the rest stacked

    # one sample: the law at the state reached, then its steps with the commands held
    pid, sample = ca.MX.sym("pid", len(PID_STATE)), ca.MX.sym("sample", len(SAMPLE_ROWS))
    block, q = ca.MX.sym("steps", len(STEP_ROWS), steps_per_sample), ca.MX.sym("q", n_q)
    commands, next_pid = law(x[ankle], pid, sample, q)
    states = steps(x, ca.repmat(commands, 1, steps_per_sample), block,
                   ca.repmat(p, 1, steps_per_sample))
    one = ca.Function("dropfoot_sample", [x, pid, sample, block, p, q],
                      [states[:, -1], next_pid, commands, states])
    chain = one.mapaccum("dropfoot_samples", samples, [0, 1], [0, 1])

    x0, pid0 = ca.MX.sym("x0", n_x), ca.MX.sym("pid0", len(PID_STATE))
    table = ca.MX.sym("samples", len(SAMPLE_ROWS), samples)
    grid = ca.MX.sym("steps", len(STEP_ROWS), steps_per_sample * samples)
    p_all, q_all = ca.MX.sym("p", n_p), ca.MX.sym("q", n_q)
    ends, pids, u_all, x_all = chain(x0, pid0, table, grid, ca.repmat(p_all, 1, samples),
                                     ca.repmat(q_all, 1, samples))
    return ca.Function(_function_name(controller, steps_per_sample, samples),
                       [x0, pid0, table, grid, p_all, q_all],
                       [x_all, u_all, ends[:, -1], pids[:, -1]],
                       ["x0", "pid0", "samples", "steps", "p", "q"],
                       ["X", "U", "x_end", "pid_end"])


def _function_name(controller: str, steps_per_sample: int, samples: int) -> str:
    return f"dropfoot_loop_{controller}_{steps_per_sample}x{samples}"


def native_source(controller: str) -> str:
    """C of the native loop: casadi's code for ``dropfoot_law`` (the controller's law) and
    ``dropfoot_rk4_step`` (:func:`~dropfoot.model.codegen.step_function`), the sizes from the
    Python tables, then the driver ``loop_driver.c`` (no equation in it) calling them."""
    import casadi as ca

    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator("dropfoot_loop.c", {"with_header": False})
        gen.add(_law_function(controller, "dropfoot_law"))
        gen.add(step_function())
        generated = Path(gen.generate(tmp + os.sep)).read_text(encoding="utf-8")
    sizes = {"N_X": len(STATE_NAMES), "N_U": COMMANDS, "N_PID": len(PID_STATE),
             "N_SAMPLE": len(SAMPLE_ROWS), "N_STEP": len(STEP_ROWS),
             "ANKLE_THETA": STATE_NAMES.index("ankle.theta")}
    defines = "".join(f"#define DROPFOOT_{k} {v}\n" for k, v in sizes.items())
    return generated + "\n" + defines + _DRIVER.read_text(encoding="utf-8")


_DRIVER = Path(__file__).with_name("loop_driver.c")

_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


class NativeLoop:
    """The compiled loop of one controller: a whole run in one C call (``dropfoot_loop_run``).

    Parameters
    ----------
    library
        The shared library built from :func:`native_source`.
    key
        Its cache key (SHA-256 of the source, 16 hex digits).
    """

    compiled = True

    def __init__(self, library: Path, key: str) -> None:
        self.library, self.key = library, key
        self._dll = ctypes.CDLL(str(library))
        run = self._dll.dropfoot_loop_run
        run.restype = ctypes.c_int
        run.argtypes = [ctypes.c_long, ctypes.c_long] + [_DOUBLES] * 8
        self._run = run

    def run(self, samples: np.ndarray, steps: np.ndarray, m: int, x0: np.ndarray,
            p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States after every step slot ``(n_samples * m, n_x)`` and commands per sample
        ``(n_samples, 3)`` from the tables (rows: a sample or a step, as the Schedule)."""
        n = len(samples)
        x = np.array(x0, dtype=float)
        pid = np.zeros(len(PID_STATE))
        x_out = np.empty((n * m, len(STATE_NAMES)))
        u_out = np.empty((n, COMMANDS))
        status = self._run(n, m, x, pid, np.ascontiguousarray(samples, dtype=float),
                           np.ascontiguousarray(steps, dtype=float),
                           np.ascontiguousarray(p, dtype=float),
                           np.ascontiguousarray(q, dtype=float), x_out, u_out)
        if status:
            raise RuntimeError(f"the compiled loop failed (status {status}, {self.library})")
        return x_out, u_out


class EvaluatorLoop:
    """The fallback without a C compiler: :func:`closed_loop_function` on casadi's evaluator,
    ``samples`` control samples per call, numpy buffers bound once."""

    compiled = False
    library = None

    def __init__(self, controller: str, m: int, samples: int) -> None:
        function = closed_loop_function(controller, m, samples)
        n_p, n_q = len(PARAMETER_NAMES), len(controller_parameter_names(controller))
        self.key = source_key(generate_source(function))
        n_x = len(STATE_NAMES)
        self.m, self.samples = m, samples
        self.x0, self.pid0 = np.zeros(n_x), np.zeros(len(PID_STATE))
        self.sample_in = np.zeros(len(SAMPLE_ROWS) * samples)
        self.step_in = np.zeros(len(STEP_ROWS) * m * samples)
        self.p, self.q = np.zeros(n_p), np.zeros(n_q)
        self.x_out = np.zeros(n_x * m * samples)
        self.u_out = np.zeros(COMMANDS * samples)
        self.x_end, self.pid_end = np.zeros(n_x), np.zeros(len(PID_STATE))
        self.buffer, self.evaluate = function.buffer()
        # casadi reads and writes these arrays in place (they must stay alive and contiguous)
        for i, array in enumerate((self.x0, self.pid0, self.sample_in, self.step_in, self.p,
                                   self.q)):
            self.buffer.set_arg(i, memoryview(array))
        for i, array in enumerate((self.x_out, self.u_out, self.x_end, self.pid_end)):
            self.buffer.set_res(i, memoryview(array))

    def run(self, samples: np.ndarray, steps: np.ndarray, m: int, x0: np.ndarray,
            p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`NativeLoop.run`, ``self.samples`` samples per call of the evaluator."""
        if m != self.m:
            raise ValueError(f"built for {self.m} steps per sample, got {m}")
        n_x, s, n = len(STATE_NAMES), self.samples, len(samples)
        states = np.empty((n * m, n_x))
        commands = np.empty((n, COMMANDS))
        samples_in = self.sample_in.reshape(s, len(SAMPLE_ROWS))  # a row per column
        steps_in = self.step_in.reshape(s * m, len(STEP_ROWS))
        self.x0[:], self.pid0[:], self.p[:], self.q[:] = x0, 0.0, p, q
        for first in range(0, n, s):
            count = min(s, n - first)
            samples_in[:] = 0.0
            samples_in[:count] = samples[first:first + count]
            steps_in[:] = 0.0
            steps_in[:count * m] = steps[first * m:(first + count) * m]
            self.evaluate()
            states[first * m:(first + count) * m] = self.x_out.reshape(s * m, n_x)[:count * m]
            commands[first:first + count] = self.u_out.reshape(s, COMMANDS)[:count]
            self.x0[:], self.pid0[:] = self.x_end, self.pid_end
        return states, commands


EVALUATOR_SAMPLES = 48
"""Control samples per call of the fallback evaluator (a cycle of 1.1 s at 40 Hz is 44)."""


def compiled_closed_loop(controller: str, m: int) -> NativeLoop | EvaluatorLoop:
    """The loop of ``controller`` compiled to C and loaded (cached on disk by the hash of its
    source and per process), or, without a C compiler, the casadi evaluator with a one-line
    warning. ``m``: step slots per sample (the fallback is built for it; the native loop takes
    any)."""
    compiler = codegen.find_compiler()  # through the module: tests and benches switch it
    if compiler is not None:
        try:
            return _native(controller, compiler)
        except RuntimeError as failed:  # a broken tool chain: the same numbers, slower
            return _evaluator(controller, m, str(failed).splitlines()[0])
    return _evaluator(controller, m, "no C compiler found")


@lru_cache(maxsize=8)
def _native(controller: str, compiler: str) -> NativeLoop:
    if controller not in _COMPILED_CONTROLLERS:
        raise ValueError(f"no compiled law for controller '{controller}': allowed "
                         f"{', '.join(_COMPILED_CONTROLLERS)}")
    source = native_source(controller)
    key = source_key(source)
    library = cache_dir() / f"{key}.so"
    if not library.exists():
        codegen.compile_library(source, library, compiler)
    return NativeLoop(library, key)


@lru_cache(maxsize=8)
def _evaluator(controller: str, m: int, why: str) -> EvaluatorLoop:
    warnings.warn(f"dropfoot compiled engine: {why}, using the casadi evaluator (same "
                  f"results, slower)", RuntimeWarning, stacklevel=3)
    return EvaluatorLoop(controller, m, EVALUATOR_SAMPLES)


def clear_caches() -> None:
    """Forget the loops loaded in this process (tests switch caches and compilers)."""
    _native.cache_clear()
    _evaluator.cache_clear()
