"""``dropfoot device-sim``: the emulated devices on pseudo-terminals, the virtual patient behind.

Two pseudo-terminals, one per device, each served by a thread:

* the **stimulator**: :class:`~dropfoot.devicesim.rehastim.RehaStim2Emulator`, which the
  unmodified ``pysciencemode`` client talks to as to a RehaStim2 (``docs/sciencemode.md``);
* the **I/O board**: :class:`~dropfoot.devicesim.board.BoardEmulator` (``docs/board-protocol.md``).

Both act on one :class:`~dropfoot.devicesim.patient.VirtualPatient` (the plant and gait FMUs),
which each advances to the time at which it reads it. The slave side of each terminal is put in
raw mode and kept open here, so that a client that closes and reopens the port finds it as a
serial port would be (a pseudo-terminal whose slave side has no opener reads as hung up).
"""
from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from dropfoot.devicesim.rehastim import open_pty

__all__ = ["DevicePorts", "DeviceSim", "open_pty"]


@dataclass(frozen=True)
class DevicePorts:
    """Where the emulated devices are: the serial ports a runtime opens."""

    stimulator: str
    board: str

    def write(self, path: Path | str) -> Path:
        """Write the ports as JSON to ``path`` atomically (a reader never sees half a file)."""
        path = Path(path)
        partial = path.with_name(f".{path.name}.partial")
        partial.write_text(json.dumps({"stimulator": self.stimulator, "board": self.board}) + "\n",
                           encoding="utf-8")
        os.replace(partial, path)
        return path

    @classmethod
    def read(cls, path: Path | str) -> "DevicePorts":
        """Read ports written by :meth:`write`."""
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return cls(stimulator=str(data["stimulator"]), board=str(data["board"]))


@dataclass
class DeviceSim:
    """The two emulators on their pseudo-terminals, served by threads.

    Parameters
    ----------
    patient
        The virtual patient both devices act on.
    stimulator, board
        The device emulators (objects with ``serve(fd, stop, clock)``).
    clock
        The devices' clock [s] (monotonic).
    """

    patient: Any
    stimulator: Any
    board: Any
    clock: Callable[[], float] = time.monotonic
    _stop: threading.Event = field(default_factory=threading.Event, init=False)
    _threads: list[threading.Thread] = field(default_factory=list, init=False)
    _fds: list[int] = field(default_factory=list, init=False)
    ports: DevicePorts | None = field(default=None, init=False)

    def start(self) -> DevicePorts:
        """Open the terminals and start serving; return their ports."""
        paths = []
        for name, device in (("stimulator", self.stimulator), ("board", self.board)):
            master, slave, path = open_pty()
            self._fds += [master, slave]
            thread = threading.Thread(target=device.serve, args=(master, self._stop, self.clock),
                                      name=f"device-sim {name}", daemon=True)
            self._threads.append(thread)
            paths.append(path)
        self.ports = DevicePorts(stimulator=paths[0], board=paths[1])
        for thread in self._threads:
            thread.start()
        return self.ports

    def alive(self) -> bool:
        """Whether every device thread still serves."""
        return all(thread.is_alive() for thread in self._threads)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop serving and close the terminals."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()

    def __enter__(self) -> "DeviceSim":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
