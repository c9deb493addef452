"""One MAVLink UDP socket on the event loop, read to the bottom on every turn of the loop.

Why not asyncio's datagram transport: it reads one datagram per socket per turn of the
event loop. The SITL's loop spends up to 20 ms a turn stepping physics and rendering, so
at `--speed 4` its peer's setpoints (80 a wall second) arrived faster than it read them:
they queued in the socket buffer, and the vehicle flew to setpoints 15-20 simulated
seconds old (measured on indoor-unstructured-3d). Here every turn reads all that waits.
"""

from __future__ import annotations

import asyncio
import socket
from typing import Callable

Address = tuple[str, int]
MAX_DATAGRAMS_PER_TURN = 4096  # a bound, so one flooding peer cannot starve the loop
MAX_DATAGRAM_BYTES = 65535


def parse_udp(url: str) -> tuple[str, str, int]:
    """`udpout:HOST:PORT` (we send there) or `udpin:HOST:PORT` (we listen there)."""
    try:
        kind, host, port = url.split(":")
        port_i = int(port)
    except ValueError:
        raise ValueError(f"expected udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}") from None
    if kind not in ("udpout", "udpin") or not 0 < port_i < 65536:
        raise ValueError(f"expected udpout:HOST:PORT or udpin:HOST:PORT, got {url!r}")
    return kind, host, port_i


class UdpLink:
    """`udpin:HOST:PORT` (listen; answer whoever speaks) or `udpout:HOST:PORT` (send there).

    `on_datagram(data, addr)` gets each datagram in arrival order. `learn_remote(link)`
    says whether the sender of the next datagram becomes where `send` goes (default: only
    while nobody is known yet, i.e. the first peer of a `udpin` link).
    """

    def __init__(self, url: str, on_datagram: Callable[[bytes, Address], None],
                 learn_remote: Callable[["UdpLink"], bool] | None = None):
        kind, host, port = parse_udp(url)
        self.remote: Address | None = (host, port) if kind == "udpout" else None
        self._on_datagram = on_datagram
        self._learn_remote = learn_remote or (lambda link: link.remote is None)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if kind == "udpin":
                self._sock.bind((host, port))
            else:
                self._sock.bind(("127.0.0.1" if host == "127.0.0.1" else "0.0.0.0", 0))
            self._sock.setblocking(False)
        except OSError:
            self._sock.close()
            raise
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def local_address(self) -> Address:
        return self._sock.getsockname()

    def start(self) -> None:
        """Read on the running event loop from now on."""
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self._sock.fileno(), self._read_all)

    def _read_all(self) -> None:
        for _ in range(MAX_DATAGRAMS_PER_TURN):
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors surface here on some systems: harmless for UDP
                continue
            if self._learn_remote(self):
                self.remote = addr
            self._on_datagram(data, addr)

    def send(self, data: bytes, addr: Address | None = None) -> None:
        """To `addr`, or to the remote; dropped if there is none yet or the socket refuses
        (UDP, like PX4: nobody listening is not an error)."""
        target = addr or self.remote
        if target is None:
            return
        try:
            self._sock.sendto(data, target)
        except OSError:
            pass

    def close(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self._sock.fileno())
            self._loop = None
        self._sock.close()
