"""The HTTP socket ``fishdreamer serve`` binds gives connections with Nagle's algorithm off.

asyncio turns TCP_NODELAY on only for sockets whose protocol is IPPROTO_TCP. A socket made with
protocol 0 passes that on to every accepted connection, and each answer written in two parts
(headers, body) then waits for the client's delayed ACK: ~40 ms added to every HTTP request.
"""

from __future__ import annotations

import asyncio
import socket

from service.cli.serve_commands import bind_socket


def test_accepted_http_connections_have_tcp_nodelay() -> None:
    listening = bind_socket("127.0.0.1", 0, "HTTP")

    async def accept_one() -> int:
        accepted: asyncio.Future[int] = asyncio.get_running_loop().create_future()

        def on_connection(_: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            accepted.set_result(writer.get_extra_info("socket").getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
            writer.close()

        server = await asyncio.start_server(on_connection, sock=listening)  # as uvicorn serves a given socket
        async with server:
            _, writer = await asyncio.open_connection(*listening.getsockname())
            try:
                return await asyncio.wait_for(accepted, 10)
            finally:
                writer.close()

    assert asyncio.run(accept_one()) != 0
