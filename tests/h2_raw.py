"""A bare HTTP/2 client for attack tests: the frames grpc's own client never sends (rapid resets, stalled messages).

Only what the attacks need: the preface, SETTINGS (acked), HEADERS as literal HPACK fields (no Huffman,
no table), DATA within the server's flow-control windows, RST_STREAM and GOAWAY detection.
"""

from __future__ import annotations

import select
import socket
import struct
import time

PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n"
DATA, HEADERS, RST_STREAM, SETTINGS, PING, GOAWAY, WINDOW_UPDATE = 0, 1, 3, 4, 6, 7, 8
END_STREAM, ACK, END_HEADERS = 0x1, 0x1, 0x4
CANCEL = 8
INITIAL_WINDOW_SIZE = 0x4


def frame(kind: int, flags: int, stream_id: int, payload: bytes = b"") -> bytes:
    return struct.pack(">I", len(payload))[1:] + bytes([kind, flags]) + struct.pack(">I", stream_id) + payload


def _hpack_length(value: int) -> bytes:
    if value < 127:
        return bytes([value])
    out, value = [127], value - 127
    while value >= 128:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    return bytes([*out, value])


def hpack_literal(headers: list[tuple[str, str]]) -> bytes:
    """Literal header fields without indexing, new names (RFC 7541 §6.2.2)."""
    out = b""
    for name, value in headers:
        out += b"\x00" + _hpack_length(len(name)) + name.encode() + _hpack_length(len(value)) + value.encode()
    return out


def grpc_request_headers(path: str, authority: str = "127.0.0.1") -> bytes:
    return hpack_literal(
        [
            (":method", "POST"),
            (":scheme", "http"),
            (":path", path),
            (":authority", authority),
            ("content-type", "application/grpc"),
            ("te", "trailers"),
        ]
    )


class RawH2:
    """One HTTP/2 connection over a plain socket; tracks the server's windows and whether it sent GOAWAY."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.create_connection((host, port), timeout=10)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.sendall(PREFACE + frame(SETTINGS, 0, 0))
        self.buffer = b""
        self.connection_window = 65535
        self.initial_window = 65535
        self.stream_windows: dict[int, int] = {}
        self.goaway = False
        self.closed = False
        self.resets: set[int] = set()
        self.next_stream = 1

    def new_stream(self) -> int:
        stream_id, self.next_stream = self.next_stream, self.next_stream + 2
        self.stream_windows[stream_id] = self.initial_window
        return stream_id

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendall(data)
            return True
        except OSError:
            self.closed = True
            return False

    def pump(self, timeout: float = 0.0) -> None:
        """Read and act on what the server sent (ack its SETTINGS and PINGs, count its windows)."""
        while not self.closed:
            readable, _, _ = select.select([self.sock], [], [], timeout)
            if not readable:
                return
            try:
                chunk = self.sock.recv(1 << 20)
            except OSError:
                chunk = b""
            if not chunk:
                self.closed = True
                return
            self.buffer += chunk
            timeout = 0.0
            while len(self.buffer) >= 9:
                length = int.from_bytes(self.buffer[:3], "big")
                if len(self.buffer) < 9 + length:
                    break
                kind, flags = self.buffer[3], self.buffer[4]
                stream_id = int.from_bytes(self.buffer[5:9], "big") & 0x7FFFFFFF
                payload, self.buffer = self.buffer[9 : 9 + length], self.buffer[9 + length :]
                self._on_frame(kind, flags, stream_id, payload)

    def _on_frame(self, kind: int, flags: int, stream_id: int, payload: bytes) -> None:
        if kind == SETTINGS and not flags & ACK:
            for offset in range(0, len(payload) - 5, 6):
                key, value = struct.unpack(">HI", payload[offset : offset + 6])
                if key == INITIAL_WINDOW_SIZE:
                    delta, self.initial_window = value - self.initial_window, value
                    for sid in self.stream_windows:
                        self.stream_windows[sid] += delta
            self.send(frame(SETTINGS, ACK, 0))
        elif kind == PING and not flags & ACK:
            self.send(frame(PING, ACK, 0, payload))
        elif kind == WINDOW_UPDATE:
            increment = int.from_bytes(payload[:4], "big") & 0x7FFFFFFF
            if stream_id == 0:
                self.connection_window += increment
            elif stream_id in self.stream_windows:
                self.stream_windows[stream_id] += increment
        elif kind == RST_STREAM:
            self.resets.add(stream_id)
        elif kind == GOAWAY:
            self.goaway = True

    def send_message_prefix(self, stream_id: int, message_length: int, seconds: float, stop_short: int = 1024) -> int:
        """A gRPC message declaring ``message_length`` bytes, sent (zeros) as far as the server's windows let
        through within ``seconds``, never its last ``stop_short`` bytes. Returns the bytes sent."""
        sent = 0
        total = 5 + message_length - stop_short
        chunk = bytes(16384)
        first = True
        deadline = time.monotonic() + seconds
        while sent < total and time.monotonic() < deadline and not self.closed and stream_id not in self.resets:
            room = min(self.connection_window, self.stream_windows[stream_id], 16384, total - sent)
            if room <= 0:
                self.pump(0.05)
                continue
            payload = struct.pack(">BI", 0, message_length) + chunk[: room - 5] if first else chunk[:room]
            first = False
            if not self.send(frame(DATA, 0, stream_id, payload)):
                break
            sent += room
            self.connection_window -= room
            self.stream_windows[stream_id] -= room
            self.pump(0.0)
        return sent

    def close(self) -> None:
        self.sock.close()
