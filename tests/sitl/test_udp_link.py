"""The SITL's UDP link reads everything waiting on each turn of a busy event loop."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest

from sitl.udp_link import UdpLink, parse_udp


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_busy_loop_still_reads_every_datagram_that_waits_in_one_turn():
    """asyncio's own datagram transport reads one per turn; a SITL busy 20 ms a turn
    then falls behind a peer sending 80 a second. This link drains the socket."""
    async def scenario():
        got = []
        link = UdpLink(f"udpin:127.0.0.1:{free_udp_port()}", lambda data, addr: got.append(data))
        link.start()
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.bind(("127.0.0.1", 0))
        try:
            for i in range(200):
                peer.sendto(b"%d" % i, link.local_address)
            time.sleep(0.05)  # the loop is busy: everything queues in the socket
            await asyncio.sleep(0)  # one turn
            await asyncio.sleep(0)
            assert got == [b"%d" % i for i in range(200)]
            assert link.remote == peer.getsockname()  # udpin answers whoever spoke first
            link.send(b"pong")
            peer.settimeout(2)
            assert peer.recvfrom(100)[0] == b"pong"
        finally:
            peer.close()
            link.close()

    asyncio.run(scenario())


def test_udpout_sends_to_its_target_before_hearing_anything_and_learns_nothing_by_default():
    async def scenario():
        target = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target.bind(("127.0.0.1", 0))
        host, port = target.getsockname()
        link = UdpLink(f"udpout:{host}:{port}", lambda data, addr: None)
        link.start()
        try:
            link.send(b"hello")
            target.settimeout(2)
            data, addr = target.recvfrom(100)
            assert data == b"hello" and link.remote == (host, port)
        finally:
            target.close()
            link.close()

    asyncio.run(scenario())


@pytest.mark.parametrize("url", ["udp:1.2.3.4:5", "udpin:host", "udpout:127.0.0.1:99999", "tcp:127.0.0.1:5"])
def test_bad_urls_are_refused_in_one_line(url):
    with pytest.raises(ValueError, match="expected udpout:HOST:PORT or udpin:HOST:PORT"):
        parse_udp(url)
