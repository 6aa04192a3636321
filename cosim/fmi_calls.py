"""The FMI calls of the master's step loop, bound once per FMU instance and run.

The loop makes, per FMU and macro step, a batched ``fmi2SetReal``, one or two batched
``fmi2GetReal`` and one ``fmi2DoStep``, always with the same value references. There are two
ways to make those calls; the master runs the same sequence of calls with the same values
through either, so the results are bit for bit the same
(``tests/cosim/test_cosim_fmi_calls.py``):

``"direct"``
    The FMU library's own ``fmi2SetReal``, ``fmi2GetReal`` and ``fmi2DoStep`` through ctypes,
    with their argument arrays (value references, values) built once. A call is one ctypes
    call and a status check.
``"fmpy"``
    fmpy's ``FMU2Slave.setReal``, ``getReal`` and ``doStep``. Each call builds its ctypes
    arrays anew and goes through fmpy's checked ``_call``, which also hands the call to an FMI
    call logger: the way to see every call (``Master(fmi_call_logger=...)``).

Either way a status above fmi2Warning raises fmpy's ``FMICallException`` (function, status),
which the master turns into a :class:`~cosim.errors.CosimError`.
"""
from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

__all__ = ["StepCalls", "CALL_PATHS", "UNBOUND", "bind_step_calls"]

CALL_PATHS = ("direct", "fmpy")
CallPath = Literal["direct", "fmpy"]
_WARNING = 1  # fmi2Warning: any status above it is a failure, as in fmpy
_TRUE = 1  # fmi2True, fmpy's default for noSetFMUStatePriorToCurrentPoint
_VALUES_ARGS = (ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                ctypes.POINTER(ctypes.c_double))
_STEP_ARGS = (ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)

Getter = Callable[[], list[float]]
Setter = Callable[[list[float]], None]


@dataclass(frozen=True)
class StepCalls:
    """The loop's calls of one instance, each with its value references bound.

    Attributes
    ----------
    set_inputs
        ``fmi2SetReal`` of the driven inputs, ``set_inputs(values)`` in their order.
    get_outputs
        ``fmi2GetReal`` of every output the master reads, in the order of its batch.
    get_feedthrough
        ``fmi2GetReal`` of the outputs with direct feedthrough.
    get_state
        ``fmi2GetReal`` of the other outputs.
    do_step
        ``fmi2DoStep(t, h)`` with the instance's communication step ``h``: ``do_step(t)``.
    """

    set_inputs: Setter
    get_outputs: Getter
    get_feedthrough: Getter
    get_state: Getter
    do_step: Callable[[float], None]


def _unbound(*args: Any) -> Any:
    raise RuntimeError("FMI call on an FMU instance that is not instantiated")


UNBOUND = StepCalls(_unbound, _unbound, _unbound, _unbound, _unbound)
"""The calls of an instance not (or no longer) instantiated: each raises RuntimeError."""


def bind_step_calls(slave: Any, path: CallPath, step: float, in_vrs: Sequence[int],
                    out_vrs: Sequence[int], ft_vrs: Sequence[int],
                    state_vrs: Sequence[int]) -> StepCalls:
    """The step calls of an instantiated ``fmpy.fmi2.FMU2Slave``, made through ``path``.

    Parameters
    ----------
    slave
        The instance (after ``fmi2Instantiate``).
    path
        ``"direct"`` or ``"fmpy"`` (module docstring).
    step
        Its communication step [s].
    in_vrs, out_vrs, ft_vrs, state_vrs
        Value references of the driven inputs, of every output read, of the feedthrough
        outputs and of the others.

    Returns
    -------
    StepCalls
    """
    if path == "direct":
        set_real = _c_function(slave, "fmi2SetReal", _VALUES_ARGS)
        get_real = _c_function(slave, "fmi2GetReal", _VALUES_ARGS)
        do_step = _c_function(slave, "fmi2DoStep", _STEP_ARGS)
        c = slave.component
        return StepCalls(_direct_setter(set_real, c, in_vrs), _direct_getter(get_real, c, out_vrs),
                         _direct_getter(get_real, c, ft_vrs),
                         _direct_getter(get_real, c, state_vrs), _direct_step(do_step, c, step))
    if path == "fmpy":
        return StepCalls(lambda values: slave.setReal(in_vrs, values),
                         lambda: slave.getReal(out_vrs), lambda: slave.getReal(ft_vrs),
                         lambda: slave.getReal(state_vrs), lambda t: slave.doStep(t, step))
    raise ValueError(f"FMI call path must be one of {CALL_PATHS}, got {path!r}")


def _c_function(slave: Any, name: str, argtypes: tuple) -> Any:
    """A ctypes function of the FMU's library with its FMI 2.0 signature.

    ``dll[name]`` makes a new function object, so fmpy's own (``dll.name``, with the signature
    fmpy gave it) is left as it is.
    """
    function = slave.dll[name]
    function.argtypes = argtypes
    function.restype = ctypes.c_int
    return function


def _failed(function: str, status: int) -> Exception:
    from fmpy.fmi1 import FMICallException

    return FMICallException(function=function, status=status)


def _direct_getter(get_real: Any, component: int, vrs: Sequence[int]) -> Getter:
    n = len(vrs)
    refs = (ctypes.c_uint * n)(*vrs)
    values = (ctypes.c_double * n)()

    def get() -> list[float]:
        status = get_real(component, refs, n, values)
        if status > _WARNING:
            raise _failed("fmi2GetReal", status)
        return values[:]  # Python floats

    return get


def _direct_setter(set_real: Any, component: int, vrs: Sequence[int]) -> Setter:
    n = len(vrs)
    refs = (ctypes.c_uint * n)(*vrs)
    values: Any = (ctypes.c_double * n)()  # typeshed's Array refuses a list[float] slice

    def set_(new: list[float]) -> None:
        values[:] = new
        status = set_real(component, refs, n, values)
        if status > _WARNING:
            raise _failed("fmi2SetReal", status)

    return set_


def _direct_step(do_step: Any, component: int, step: float) -> Callable[[float], None]:
    def step_(t: float) -> None:
        status = do_step(component, t, step, _TRUE)
        if status > _WARNING:
            raise _failed("fmi2DoStep", status)

    return step_
