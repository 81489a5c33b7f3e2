"""Servers that accept TCP connections but are not Ray, for the --address tests: one that never answers, a real
HTTP server (`python -m http.server`), and one that closes each connection at once."""
from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import threading
import time

KINDS = ("silent", "http", "closes")


class Listener:
    """Accepts connections on HOST:PORT in a thread: holds them open and silent, or (``close_at_once``) closes
    each as it comes. ``accepted`` lists the held ones."""

    def __init__(self, host: str, port: int, close_at_once: bool = False):
        self.server = socket.create_server((host, port), backlog=64)
        self.close_at_once = close_at_once
        self.accepted: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self.server.accept()
            except OSError:  # closed
                return
            if self.close_at_once:
                conn.close()
            else:
                self.accepted.append(conn)

    def wait_accepted(self, count: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while len(self.accepted) < count and time.monotonic() < deadline:
            time.sleep(0.05)
        return len(self.accepted) >= count

    def peers_gone(self, timeout: float) -> bool:
        """True once every held connection has been closed by its other end (that process has ended)."""
        deadline = time.monotonic() + timeout
        for conn in self.accepted:
            conn.settimeout(max(deadline - time.monotonic(), 0.01))
            try:
                while conn.recv(65536):  # what a client sends, until its end closes
                    pass
            except TimeoutError:
                return False
            except OSError:  # reset: the other end is gone too
                pass
        return True

    def close(self) -> None:
        self.server.close()
        for conn in self.accepted:
            conn.close()


@contextlib.contextmanager
def not_ray(kind: str, host: str, port: int):
    """Run a server of ``kind`` (one of KINDS) on HOST:PORT for the block; yields its Listener (None for http)."""
    if kind == "http":
        server = subprocess.Popen([sys.executable, "-m", "http.server", "--bind", host, str(port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 30
            while True:
                try:
                    socket.create_connection((host, port), timeout=1).close()
                    break
                except OSError:
                    assert time.monotonic() < deadline and server.poll() is None, "http.server did not start"
                    time.sleep(0.1)
            yield None
        finally:
            server.terminate()
            server.wait(timeout=30)
    else:
        listener = Listener(host, port, close_at_once=kind == "closes")
        try:
            yield listener
        finally:
            listener.close()
