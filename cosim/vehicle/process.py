"""The vehicle in a child process: :func:`spawn_vehicle`, :class:`VehicleProcess`."""

from __future__ import annotations

import contextlib
import os
import selectors
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

from cosim import mavlink as ml
from cosim.vehicle.config import VehicleConfig

READY_PREFIX = "memcosim-vehicle listening on "


class VehicleProcess:
    """A vehicle running as ``python -m cosim.vehicle`` in a child process."""

    def __init__(self, process: subprocess.Popen[str], address: str, stderr_fd: int) -> None:
        self.process = process
        self.address = address  # udpout:HOST:PORT, for cosim.link.Link.udp
        self._stderr_fd: int | None = stderr_fd  # an unlinked temporary file: nothing to leak

    def stderr_text(self) -> str:
        """What the child has written to stderr so far (its log)."""
        fd = self._stderr_fd
        if fd is None:
            return ""
        try:
            size = os.fstat(fd).st_size
            data = os.pread(fd, min(size, 1 << 20), max(0, size - (1 << 20)))
        except OSError:
            return ""
        return data.decode("utf-8", errors="replace")

    def exit_report(self) -> str:
        """One line: the child's exit status and the tail of its log (for error messages)."""
        code = self.process.poll()
        lines = [line.strip() for line in self.stderr_text().splitlines() if line.strip()]
        tail = " | ".join(lines[-3:]) if lines else "nothing"
        state = "is still running" if code is None else f"exited with code {code}"
        return f"the vehicle process {state}; its log ends: {tail}"

    def close(self, timeout_s: float = 5.0) -> int | None:
        """Stop the child (SIGTERM, then SIGKILL after ``timeout_s``); its exit status."""
        proc = self.process
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout_s)
        if proc.stdout is not None:
            proc.stdout.close()
        if self._stderr_fd is not None:
            os.close(self._stderr_fd)
            self._stderr_fd = None
        return proc.returncode

    def __enter__(self) -> VehicleProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def spawn_vehicle(
    config: VehicleConfig,
    key_file: str | os.PathLike[str] | None,
    *,
    key: bytes | None = None,
    listen: str = "udpin:127.0.0.1:0",
    idle_exit_s: float = 60.0,
    startup_timeout_s: float = 60.0,
    extra_args: Iterable[str] = (),
) -> VehicleProcess:
    """Start a vehicle process and wait for it to listen.

    The signing key comes from ``key_file``, or is handed to the child on its stdin when
    ``key`` is given instead (no key file on disk at all); neither runs unsigned. The child
    exits by itself when this process is gone (it polls its parent's pid) and after
    ``idle_exit_s`` without a valid message. Its stderr goes to a temporary file that is
    unlinked at once (read it with :meth:`VehicleProcess.stderr_text`), so no exit path of
    either process leaves a file behind; an interrupt during start-up stops the child.
    """
    if key is not None and key_file is not None:
        raise ValueError("give the vehicle's key as key_file or as key, not both")
    args = [sys.executable, "-m", "cosim.vehicle", "--listen", listen, *config.to_args()]
    args += ["--idle-exit", repr(idle_exit_s), "--parent-pid", str(os.getpid())]
    if key is not None:
        args += ["--key-stdin"]
    elif key_file is not None:
        args += ["--key-file", str(key_file)]
    else:
        args += ["--unsigned"]
    args += list(extra_args)
    fd, stderr_name = tempfile.mkstemp(prefix="memcosim-vehicle-", suffix=".log")
    os.unlink(stderr_name)
    root = str(Path(__file__).resolve().parents[2])  # the checkout: cosim.vehicle importable
    try:
        proc = subprocess.Popen(
            args,
            stdin=subprocess.PIPE if key is not None else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=fd,
            text=True,
            cwd=root,
        )
    except BaseException:
        os.close(fd)
        raise
    child = VehicleProcess(proc, "", fd)
    try:
        if key is not None:
            assert proc.stdin is not None
            with contextlib.suppress(BrokenPipeError):
                proc.stdin.write(key.hex() + "\n")
                proc.stdin.close()
        line = _ready_line(proc, startup_timeout_s)
        if not line.startswith(READY_PREFIX):
            detail = child.stderr_text().strip().splitlines()
            reason = detail[-1] if detail else "no ready line within the start-up timeout"
            raise RuntimeError(f"the vehicle process did not start: {reason}")
        _mode, host, port = ml.parse_address(line[len(READY_PREFIX) :].strip())
    except BaseException:  # a failed start, or Ctrl-C while waiting: stop the child
        child.close()
        raise
    child.address = f"udpout:{host}:{port}"
    return child


def _ready_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    """The child's first stdout line, or "" if it exits or stays silent for ``timeout_s``."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as selector:
        selector.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if selector.select(max(0.0, min(0.5, deadline - time.monotonic()))):
                return proc.stdout.readline()
            if proc.poll() is not None:
                break
    return ""
