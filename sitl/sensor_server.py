"""The sensor stream's TCP server (asyncio edge): every client gets every frame it can keep up with."""

from __future__ import annotations

import asyncio

from mapping.sensor_wire import encode_depth, encode_detections

_MAX_BACKLOG_BYTES = 1024 * 1024  # a client this far behind (~6 frames of 320 x 240) skips frames: late frames are worse than none


def parse_tcp(url: str) -> tuple[str, int]:
    try:
        kind, host, port = url.split(":")
        port_i = int(port)
    except ValueError:
        raise ValueError(f"expected tcp:HOST:PORT, got {url!r}") from None
    if kind != "tcp" or not 0 < port_i < 65536:
        raise ValueError(f"expected tcp:HOST:PORT, got {url!r}")
    return host, port_i


class SensorServer:
    def __init__(self, url: str):
        self.host, self.port = parse_tcp(url)
        self.clients: set[asyncio.StreamWriter] = set()
        self.server = None
        self.skipped = 0

    async def start(self) -> None:
        self.server = await asyncio.start_server(self._client, self.host, self.port)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.clients.add(writer)
        try:
            while await reader.read(1024):  # clients send nothing; EOF ends them
                pass
        except (ConnectionError, OSError):
            pass
        finally:
            self.clients.discard(writer)
            writer.close()

    def has_clients(self) -> bool:
        return bool(self.clients)

    async def publish(self, frame) -> None:
        depth, detections = frame
        data = encode_depth(depth) + encode_detections(detections)
        for writer in list(self.clients):
            transport = writer.transport
            if transport.is_closing():
                self.clients.discard(writer)
                continue
            if transport.get_write_buffer_size() > _MAX_BACKLOG_BYTES:
                self.skipped += 1
                continue
            writer.write(data)

    async def stop(self) -> None:
        for writer in list(self.clients):
            writer.close()
        if self.server:
            self.server.close()
            await self.server.wait_closed()
