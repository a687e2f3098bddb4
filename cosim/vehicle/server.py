"""The vehicle on a UDP socket: :class:`VehicleServer`."""

from __future__ import annotations

import math
import os
import select
import socket
import sys
import threading
import time

from cosim import mavlink as ml
from cosim.vehicle.autopilot import Vehicle

#: How often the serving loop looks for its parent process and wakes up when idle [s].
PARENT_CHECK_S = 0.2


def _is_loopback(host: str) -> bool:
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except OSError:
        return False
    return all(str(info[4][0]).startswith("127.") for info in infos)


class VehicleServer:
    """A :class:`Vehicle` on a UDP socket (``udpin:HOST:PORT``; port 0 picks a free one)."""

    def __init__(self, vehicle: Vehicle, listen: str = "udpin:127.0.0.1:14560") -> None:
        mode, host, port = ml.parse_address(listen, default_mode="udpin")
        if mode != "udpin":
            raise ValueError(f"--listen {listen!r}: the vehicle listens, use udpin:HOST:PORT")
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise ValueError(f"--listen {listen!r}: cannot bind: {exc.strerror}") from None
        self.sock.setblocking(False)
        self._poll = select.poll()
        self._poll.register(self.sock, select.POLLIN)
        self.host, self.port = self.sock.getsockname()[:2]
        self.loopback = _is_loopback(host)
        self._stop = threading.Event()
        self.last_valid = time.monotonic()
        self.parent_pid: int | None = None  # stop when this is no longer our parent

    @property
    def address(self) -> str:
        """The address a companion connects to: ``udpout:HOST:PORT``."""
        return f"udpout:{self.host}:{self.port}"

    @property
    def listen_address(self) -> str:
        return f"udpin:{self.host}:{self.port}"

    def stop(self) -> None:
        """Ask :meth:`serve` to return (thread-safe)."""
        self._stop.set()

    def _send_outbox(self) -> None:
        outbox = self.vehicle.take_outbox()
        if not outbox:
            return
        for peer in list(self.vehicle.peers):
            for datagram in outbox:
                try:
                    self.sock.sendto(datagram, peer)
                except OSError:
                    self.vehicle.stats.send_errors += 1

    def serve(self, *, idle_exit_s: float | None = None, max_s: float | None = None) -> None:
        """Serve until :meth:`stop`, ``idle_exit_s`` without a valid message, ``max_s``, or
        (with :attr:`parent_pid` set) the parent process is gone (checked every ≤ 0.4 s).

        One datagram is read per wait (the wait returns at once while more are queued), so
        a lockstep step costs three system calls: the wait, the read and the reply."""
        vehicle = self.vehicle
        started = time.monotonic()
        self.last_valid = started
        parent_checked = -math.inf
        while not self._stop.is_set():
            now = time.monotonic()
            if self.parent_pid is not None and now - parent_checked >= PARENT_CHECK_S:
                parent_checked = now
                if os.getppid() != self.parent_pid:
                    sys.stderr.write(f"vehicle: parent process {self.parent_pid} has gone\n")
                    break
            if idle_exit_s is not None and now - self.last_valid > idle_exit_s:
                break
            if max_s is not None and now - started > max_s:
                break
            next_tick = vehicle.tick(now)
            self._send_outbox()
            wait = min(PARENT_CHECK_S, max(0.0, next_tick - time.monotonic()))
            if not self._wait_readable(wait):
                continue
            try:
                data, peer = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                continue  # e.g. ICMP port unreachable from a peer that went away
            before = vehicle.codec.counters.accepted
            vehicle.handle_datagram(data, peer)
            if vehicle.codec.counters.accepted > before:
                self.last_valid = time.monotonic()
            self._send_outbox()

    def _wait_readable(self, timeout: float) -> bool:
        return bool(self._poll.poll(timeout * 1000.0))

    def close(self) -> None:
        self.sock.close()
