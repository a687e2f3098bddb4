"""The multirotor FMU driven from Python, one control period at a time (through fmpy).

:class:`Multirotor` loads the FMU that :func:`fmu.build.fmu_path` builds (or a given ``.fmu``),
sets its parameters, and advances it with :meth:`Multirotor.step`; each step is one
``fmi2DoStep`` of exactly the requested length (a whole number of the FMU's fixed internal
sub-steps). :meth:`Multirotor.reset` re-initializes it at a new start pose without reloading
the library. The model, its equations and its parameter sources: ``readme.md`` beside this
file.

Usage::

    from fmu.multirotor import Multirotor
    with Multirotor({"v_max_xy": 3.0}, start=(0.0, 0.0, -10.0, 0.0)) as vehicle:
        state = vehicle.step((5.0, 0.0, -10.0, 0.0), 0.1)
        print(state.x, state.vx, state.power, state.energy)
"""

from __future__ import annotations

import contextlib
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

from memcosim.records import field_names, frozen_record

INPUTS = ("x_sp", "y_sp", "z_sp", "yaw_sp")
OUTPUTS = (
    "x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az",
    "roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate",
    "power", "energy", "thrust_ratio",
)  # fmt: skip


#: fmi2Warning (FMI 2.0 ``fmi2Status``): a call returning a worse status failed.
FMI2_WARNING = 1


class FMUError(RuntimeError):
    """The FMU refused a call; the message is the FMU's own log message."""


@dataclass(frozen=True)
class MultirotorState:
    """The FMU's outputs after a step: NED position (m), velocity (m/s), acceleration (m/s²),
    Euler angles (rad) and their mean rates over the step (rad/s), propulsion power (W),
    energy since the last reset (J), thrust over weight, and the model time (s)."""

    time: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    ax: float
    ay: float
    az: float
    roll: float
    pitch: float
    yaw: float
    roll_rate: float
    pitch_rate: float
    yaw_rate: float
    power: float
    energy: float
    thrust_ratio: float

    @property
    def position(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    @property
    def velocity(self) -> tuple[float, float, float]:
        return (self.vx, self.vy, self.vz)


_STATE_FIELDS = field_names(MultirotorState)
assert _STATE_FIELDS[1:] == OUTPUTS


class Multirotor:
    """One instance of the multirotor FMU.

    Parameters
    ----------
    params:
        FMU parameter values by name (see ``modelDescription.xml``; unknown names are a
        ``ValueError``); ``x0``..``yaw0`` are better given as ``start``.
    start:
        Initial pose ``(x, y, z, yaw)`` (NED metres, radians); also the first setpoint.
    fmu:
        A ``.fmu`` file; default: the cached build of ``fmu/multirotor``.
    """

    def __init__(
        self,
        params: Mapping[str, float] | None = None,
        *,
        start: Sequence[float] | None = None,
        fmu: str | os.PathLike[str] | None = None,
    ) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        if fmu is None:
            from fmu.build import fmu_path

            fmu = fmu_path("multirotor")
        self.fmu_file = Path(fmu)
        md = read_model_description(str(self.fmu_file))
        self._vr = {v.name: v.valueReference for v in md.modelVariables}
        self._causality = {v.name: v.causality for v in md.modelVariables}
        self.defaults = {
            v.name: float(v.start)
            for v in md.modelVariables
            if v.causality == "parameter" and v.start is not None
        }
        self._in_vr = [self._vr[n] for n in INPUTS]
        self._out_vr = [self._vr[n] for n in OUTPUTS]
        self._messages: list[str] = []
        self._unzipdir = extract(str(self.fmu_file))
        self._slave = None
        self._initialized = False
        self._fresh = True

        def _log(  # C callback: never raise
            _env: Any, _name: bytes, status: int, _category: bytes, message: bytes
        ) -> None:
            try:
                self._messages.append(message.decode("utf-8", "replace"))
                del self._messages[:-20]
            except Exception:  # pragma: no cover - defensive, inside a C callback
                pass

        self._log_function = fmi2CallbackLoggerTYPE(_log)
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = self._log_function
        self._callbacks = callbacks
        slave = FMU2Slave(
            guid=md.guid,
            unzipDirectory=self._unzipdir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="multirotor",
        )
        self._call(slave.instantiate, callbacks=callbacks)
        self._slave = slave
        # The per-step calls (set the setpoint, step, read the state) go straight to the
        # FMU's C functions with ctypes arrays made once; fmpy's setReal/getReal/doStep
        # build the arrays and log-check in Python on every call.
        from fmpy.fmi2 import fmi2Real, fmi2True, fmi2ValueReference

        self._dll = slave.dll
        self._in_refs = (fmi2ValueReference * len(self._in_vr))(*self._in_vr)
        self._in_values = (fmi2Real * len(self._in_vr))()
        self._out_refs = (fmi2ValueReference * len(self._out_vr))(*self._out_vr)
        self._out_values = (fmi2Real * len(self._out_vr))()
        self._no_prior_state = fmi2True
        self.params: dict[str, float] = {}
        self.time = 0.0
        self._substeps = 0
        self.reset(start, params)

    # -- FMI calls ------------------------------------------------------------------------

    def _call(self, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        from fmpy.fmi1 import FMICallException

        self._messages.clear()
        try:
            return function(*args, **kwargs)
        except FMICallException as exc:
            detail = "; ".join(self._messages) or str(exc)
            raise FMUError(detail) from None
        except Exception as exc:  # fmpy raises a bare Exception if instantiation fails
            detail = "; ".join(self._messages) or str(exc)
            raise FMUError(detail) from None

    def _check_params(self, params: Mapping[str, float]) -> dict[str, float]:
        clean = {}
        for name, value in params.items():
            if self._causality.get(name) != "parameter":
                allowed = ", ".join(sorted(self.defaults))
                raise ValueError(f"unknown FMU parameter {name!r}; allowed: {allowed}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"FMU parameter {name} must be finite, got {value}")
            clean[name] = value
        return clean

    def reset(
        self,
        start: Sequence[float] | None = None,
        params: Mapping[str, float] | None = None,
    ) -> MultirotorState:
        """Re-initialize at ``start`` = ``(x, y, z, yaw)``, at rest, energy 0, time 0.

        ``params`` (if given) update the parameters kept from earlier calls.
        """
        slave = self._open_slave()
        merged = dict(self.params)
        if params:
            merged.update(self._check_params(params))
        if start is not None:
            x, y, z, yaw = (float(v) for v in start)
            if not all(math.isfinite(v) for v in (x, y, z, yaw)):
                raise ValueError(f"start pose must be finite, got {tuple(start)}")
            merged.update(x0=x, y0=y, z0=z, yaw0=yaw)
        pose = [merged.get(n, self.defaults[n]) for n in ("x0", "y0", "z0", "yaw0")]
        if not self._fresh:
            self._call(slave.reset)
        self._fresh = False
        self._initialized = False
        names = sorted(merged)
        if names:
            self._call(slave.setReal, [self._vr[n] for n in names], [merged[n] for n in names])
        self._call(slave.setReal, self._in_vr, pose)
        self._call(slave.setupExperiment, startTime=0.0)
        self._call(slave.enterInitializationMode)
        self._call(slave.exitInitializationMode)
        self._initialized = True
        self.params = merged
        self.h = self.params.get("h_internal", self.defaults["h_internal"])
        self.time = 0.0
        self._substeps = 0
        self.state = self._read()
        return self.state

    def _open_slave(self) -> Any:
        """The FMU instance (fmpy's FMU2Slave); ``FMUError`` once :meth:`close` ran."""
        if self._slave is None:
            raise FMUError("the FMU has been closed")
        return self._slave

    def _check(self, function: str, status: int) -> None:
        """Raise :class:`FMUError` for an FMI status worse than fmi2Warning (as fmpy does)."""
        if status > FMI2_WARNING:
            detail = "; ".join(self._messages) or f"{function} failed with status {status}"
            raise FMUError(detail)

    def _read(self) -> MultirotorState:
        slave = self._open_slave()
        self._messages.clear()
        refs, values = self._out_refs, self._out_values
        self._check("fmi2GetReal", self._dll.fmi2GetReal(slave.component, refs, len(refs), values))
        # values[:] copies the ctypes array in one C call (iterating it is ~0.15 µs a value)
        return frozen_record(MultirotorState, _STATE_FIELDS, [self.time, *values[:]])

    def step(self, setpoint: Sequence[float], dt: float) -> MultirotorState:
        """Advance by ``dt`` seconds towards ``setpoint`` = ``(x, y, z, yaw)``; the new state.

        ``dt`` must be a whole number of internal sub-steps (``h_internal``, 1 ms by default).
        """
        slave = self._open_slave()
        sp = [float(v) for v in setpoint]
        if len(sp) != 4 or not all(map(math.isfinite, sp)):
            raise ValueError(f"setpoint must be 4 finite numbers (x, y, z, yaw), got {setpoint}")
        n = round(dt / self.h)
        if n < 1 or abs(n * self.h - dt) > 1e-9 * max(1.0, dt):
            raise ValueError(f"dt must be a positive multiple of h_internal={self.h}, got {dt}")
        self._messages.clear()
        self._in_values[:] = sp
        dll, component, refs = self._dll, slave.component, self._in_refs
        self._check("fmi2SetReal", dll.fmi2SetReal(component, refs, len(refs), self._in_values))
        self._messages.clear()
        self._check("fmi2DoStep", dll.fmi2DoStep(component, self.time, dt, self._no_prior_state))
        self._substeps += n
        self.time = self._substeps * self.h
        self.state = self._read()
        return self.state

    def get_fmu_state(self) -> bytes:
        """The FMU's complete state, serialized (restore with :meth:`set_fmu_state`)."""
        slave = self._open_slave()
        handle = self._call(slave.getFMUstate)
        try:
            return bytes(self._call(slave.serializeFMUstate, handle))
        finally:
            slave.freeFMUstate(handle)

    def set_fmu_state(self, data: bytes, time: float) -> MultirotorState:
        """Restore a state from :meth:`get_fmu_state` taken at model time ``time``."""
        slave = self._open_slave()
        handle = self._call(slave.deSerializeFMUstate, bytes(data))
        try:
            self._call(slave.setFMUstate, handle)
        finally:
            slave.freeFMUstate(handle)
        self._substeps = round(time / self.h)
        self.time = self._substeps * self.h
        self.state = self._read()
        return self.state

    def close(self) -> None:
        """Terminate and free the instance and delete the unpacked FMU (idempotent)."""
        slave, self._slave = self._slave, None
        if slave is not None:
            try:
                if self._initialized:
                    slave.terminate()
            except Exception:
                pass
            with contextlib.suppress(Exception):
                slave.freeInstance()
        if self._unzipdir:
            shutil.rmtree(self._unzipdir, ignore_errors=True)
            self._unzipdir = None

    def __enter__(self) -> Multirotor:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        with contextlib.suppress(Exception):
            self.close()
