"""A small fmpy harness for driving one FMU in the tests (the real master comes with cosim/)."""
from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import (
    FMU2Slave,
    defaultCallbacks,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

C_HOST_SOURCE = Path(__file__).parent / "fmi" / "c_host" / "fmu_host.c"
"""The minimal FMI 2.0 C host of the tests (the kind of program a non-Python tool is)."""


def compile_c(source: Path, out: Path, *, shared: bool = False) -> Path:
    """Compile one C file with gcc against fmpy's FMI 2.0 headers, warnings as errors: an
    executable linked with libdl, or a shared library (``shared``). Skips the calling test when
    gcc is missing."""
    import fmpy

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip(f"gcc not found: {source.name} cannot be compiled")
    kind = ["-shared", "-fPIC"] if shared else []
    libraries = [] if shared else ["-ldl"]
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", *kind, f"-I{headers}",
                    str(source), *libraries, "-o", str(out)], check=True)
    return out


_EXTRACTED: dict[str, str] = {}


class Driven:
    """One instantiated FMU with its log captured in :attr:`messages`."""

    def __init__(self, fmu: Path, instance: str = "instance", params: dict | None = None):
        key = str(fmu)
        if key not in _EXTRACTED:
            _EXTRACTED[key] = extract(key)
        self.md = read_model_description(key)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def log(env, name, status, category, message):
            self.messages.append((status, message.decode(errors="replace")))

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(log)
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=_EXTRACTED[key],
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=instance)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        if params:
            self.set(params)
        self.time = 0.0

    def initialize(self) -> "Driven":
        self.slave.exitInitializationMode()
        return self

    def set(self, values: dict) -> None:
        self.slave.setReal([self.vr[k] for k in values], [float(v) for v in values.values()])

    def get(self, names) -> list[float]:
        return self.slave.getReal([self.vr[n] for n in names])

    def step(self, h: float) -> None:
        self.slave.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def save(self) -> tuple:
        """The FMU state and the time, as a master saves them before a step it may roll back."""
        return self.slave.getFMUstate(), self.time

    def restore(self, saved: tuple) -> None:
        """Roll the FMU and the time back to what :meth:`save` returned."""
        state, self.time = saved
        self.slave.setFMUstate(state)

    def run(self, inputs: np.ndarray, input_names, output_names, h: float) -> np.ndarray:
        """Apply row k of ``inputs`` over step k; return outputs at t=0 and after every step.

        Outputs at step k are read with the inputs of the step that just ended, as the
        reference simulator reports them.
        """
        self.set(dict(zip(input_names, inputs[0])))
        rows = [self.get(output_names)]
        for u in inputs:
            self.set(dict(zip(input_names, u)))
            self.step(h)
            rows.append(self.get(output_names))
        return np.array(rows)

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def scenario(name: str, duration: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Time grid and held inputs that exercise a subsystem (transients, saturation, motion)."""
    t = np.arange(int(round(duration / h))) * h
    theta = 0.3 * np.sin(2 * math.pi * 0.9 * t) - 0.1
    theta_dot = 0.3 * 2 * math.pi * 0.9 * np.cos(2 * math.pi * 0.9 * t)
    if name == "muscle":
        pulse = np.where((t % 1.0) < 0.5, 260.0, 0.0) * np.minimum(1.0, t / 0.3)
        u = np.column_stack([pulse, theta, theta_dot])
    elif name == "pam_valve":
        phase = t % 1.2
        inflate = np.where(phase < 0.4, 1.0, np.where(phase < 0.5, 0.5, 0.0))
        exhaust = np.where(phase >= 0.7, 1.0, 0.0)
        u = np.column_stack([inflate, exhaust, theta, theta_dot])
    elif name == "ankle":
        fes = np.where((t % 1.0) < 0.4, 9.0, 0.0)
        pam = 4.0 * (1 + np.sin(2 * math.pi * 0.7 * t))
        ext = np.where((t % 2.0) < 1.0, -2.0, 1.0)
        stance = (t % 1.1) < 0.66  # a ground contact pulling to the same angle as the others
        u = np.column_stack([fes, pam, ext, theta, theta_dot, np.where(stance, 150.0, 0.0),
                             np.where(stance, 2.0, 0.0)])
    else:
        raise KeyError(name)
    return np.append(t, duration), u


FOREIGN_CONTROLLER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class {cls}(Fmi2Slave):
    """A controller from elsewhere (no dropfoot code): constant commands."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.theta = self.theta_dot = self.cycle_time = self.pressure = 0.0
        self.pulse_width, self.valve_inflate, self.valve_exhaust = {pulse}, 0.0, 1.0
        self.theta_ref = 0.0
        self.cycle_period, self.t_swing = 1.1, 0.66
        for name in ("theta", "theta_dot", "cycle_time", "pressure"):
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        for name in {outputs}:
            self.register_variable(Real(name, causality=Fmi2Causality.output))
        for name in ("cycle_period", "t_swing"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        return True
'''

ALL_COMMANDS = ("pulse_width", "valve_inflate", "valve_exhaust", "theta_ref")


def build_foreign_controller(folder: Path, name: str, pulse: float = 0.0,
                             outputs: tuple = ALL_COMMANDS, units: dict | None = None) -> Path:
    """Build a minimal third-party controller FMU from a separate source (no sample_period).

    ``units=None`` builds it with stock pythonfmu (no units declared at all); otherwise
    ``{variable: (unit, display_unit)}`` for every variable, through dropfoot's builder.
    """
    from dropfoot.fmi.build import FmuSource, build_fmu

    script = Path(folder) / f"{name}.py"
    script.write_text(FOREIGN_CONTROLLER.format(cls=name.title().replace("_", ""),
                                                pulse=float(pulse), outputs=repr(tuple(outputs))))
    if units is None:
        from pythonfmu.builder import FmuBuilder

        return Path(FmuBuilder.build_FMU(script, dest=folder))
    return build_fmu(FmuSource(name, str(script), ""), Path(folder), units)
