"""``fishdreamer serve``, ``fishdreamer complete`` and ``fishdreamer batch``."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import socket
import ssl
from collections.abc import Iterator

import uvicorn
from pydantic import ValidationError

from service.cli import CommandError
from service.core.settings import ServiceSettings, add_settings_arguments, settings_from_args

log = logging.getLogger("fishdreamer.serve")


def register(subparsers: argparse._SubParsersAction) -> None:
    serve = subparsers.add_parser(
        "serve",
        help="run the HTTP and gRPC service (one process, one shared batching core)",
        description="Serve POST /complete over HTTP and fishdreamer.v1 over gRPC from one batched model. "
        "Every flag can also be set as an environment variable FISHDREAMER_<NAME>.",
    )
    add_settings_arguments(serve)
    serve.set_defaults(handler=run_serve)

    from service.cli import client_commands

    client_commands.register(subparsers)


def settings_or_error(args: argparse.Namespace) -> ServiceSettings:
    try:
        return settings_from_args(args)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'settings'}: {e['msg']}" for e in exc.errors())
        raise CommandError(f"invalid settings: {problems}") from None


def run_serve(args: argparse.Namespace) -> int:
    from service.core.logging import configure_logging
    from service.core.serving import check_weights

    settings = settings_or_error(args)
    configure_logging(settings.log_level, settings.log_format)
    check_weights(settings)
    check_tls(settings)
    return asyncio.run(serve(settings))


def check_tls(settings: ServiceSettings) -> None:
    """Load each certificate/key pair now, so a bad one is a one-line error before any port is bound."""
    for transport, cert, key in (
        ("http", settings.http_tls_cert, settings.http_tls_key),
        ("grpc", settings.grpc_tls_cert, settings.grpc_tls_key),
    ):
        if cert is None or key is None:
            continue
        try:
            ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(cert, key)
        except (ssl.SSLError, OSError) as exc:
            raise CommandError(
                f"cannot use --{transport}-tls-cert {cert} with --{transport}-tls-key {key}: {exc}; "
                "pass a PEM certificate chain and its unencrypted PEM private key"
            ) from None


def bind_socket(host: str, port: int, what: str) -> socket.socket:
    """Bind before starting anything, so a taken port is a one-line error, not a traceback."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)  # TCP proto: asyncio then sets TCP_NODELAY
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise CommandError(f"cannot bind {what} to {host}:{port}: {exc.strerror}; choose another port") from None
    sock.set_inheritable(True)
    return sock


def http_base_url(host: str, port: int, tls: bool) -> str:
    """The URL a person on this machine opens: a wildcard bind address is reached through loopback."""
    shown = {"0.0.0.0": "127.0.0.1", "::": "[::1]", "": "127.0.0.1"}.get(host, f"[{host}]" if ":" in host else host)
    return f"{'https' if tls else 'http'}://{shown}:{port}"


class _UvicornServer(uvicorn.Server):
    """uvicorn without its own signal handling: ``serve`` decides when to stop both transports."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


def model_grace_after_drain_s(settings: ServiceSettings) -> float:
    """How long the model may finish its queue once the transports have drained (a stuck device exits 1 then)."""
    return max(5.0, settings.drain_timeout_s)


def longest_shutdown_s(settings: ServiceSettings) -> float:
    """SIGTERM to exit at the latest: the transports drain, then the model's grace (a pod's grace must exceed it)."""
    return settings.drain_timeout_s + model_grace_after_drain_s(settings)


async def serve(settings: ServiceSettings) -> int:
    """Run until SIGTERM/SIGINT, then stop accepting, finish what is in flight, and return 0."""
    from service.core.allocator import keep_freed_memory
    from service.core.serving import ServingCore
    from service.grpc.server import GrpcFrontEnd
    from service.http.app import create_app
    from service.http.protocol import guarded_h11_protocol

    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)

    log.info("allocator: %s", keep_freed_memory(settings.malloc_trim_threshold_mib))  # before any frame's buffers
    core = ServingCore(settings)
    http_server = http_task = grpc_front = None
    if settings.http_port:
        http_socket = bind_socket(settings.http_host, settings.http_port, "HTTP")
        config = uvicorn.Config(
            create_app(core),
            log_config=None,
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=max(1, int(settings.drain_timeout_s)),
            timeout_keep_alive=settings.http_keep_alive_timeout_s,  # type: ignore[arg-type]  # uvicorn takes a float
            # uvicorn's own check 503s a request once connections reach its limit; ours closes the (N+1)th at accept
            limit_concurrency=settings.http_limit_concurrency + 1,
            http=guarded_h11_protocol(
                settings.http_header_timeout_s, settings.http_limit_concurrency, settings.http_body_timeout_s
            ),
            ssl_certfile=str(settings.http_tls_cert) if settings.http_tls_cert else None,
            ssl_keyfile=str(settings.http_tls_key) if settings.http_tls_key else None,
        )
        http_server = _UvicornServer(config)
        http_task = asyncio.create_task(http_server.serve(sockets=[http_socket]), name="http")
        base = http_base_url(settings.http_host, http_socket.getsockname()[1], settings.http_tls_cert is not None)
        # uvicorn's own start-up lines are off (log_config=None): without this nothing says where the page is
        log.info("HTTP listening on %s; demo page %s/ ; API docs %s/docs", base, base, base)
    if settings.grpc_port:
        try:
            grpc_front = GrpcFrontEnd(core)
        except (OSError, RuntimeError) as exc:
            raise CommandError(f"cannot bind gRPC to {settings.grpc_host}:{settings.grpc_port}: {exc}") from None
        await grpc_front.start()

    start_task = asyncio.create_task(core.start(), name="model-start")
    stop_task = asyncio.create_task(stop.wait())
    watched = {start_task, stop_task} | ({http_task} if http_task else set())
    exit_code = 0
    while True:
        done, _ = await asyncio.wait(watched, return_when=asyncio.FIRST_COMPLETED)
        if start_task in done:
            watched.discard(start_task)
            if start_task.exception() is not None:
                log.error("the model failed to start: %s", start_task.exception())
                exit_code = 1
                break
            continue
        if http_task in done:  # uvicorn never ends by itself unless it failed (it logs why)
            log.error("the HTTP server stopped unexpectedly: %s", http_task.exception() or "see the log above")
            exit_code = 1
        break  # a stop signal, or the HTTP server ended on its own

    log.info("shutting down: refusing new requests, finishing the ones in flight")
    core.begin_drain()
    if not start_task.done():
        start_task.cancel()
    if http_server is not None:
        http_server.should_exit = True
    await asyncio.gather(
        http_task if http_task is not None else asyncio.sleep(0),
        grpc_front.stop(settings.drain_timeout_s) if grpc_front is not None else asyncio.sleep(0),
        return_exceptions=True,
    )
    model_grace_s = model_grace_after_drain_s(settings)
    if not await core.close(timeout_s=model_grace_s):
        # A stuck device: its thread would block interpreter exit forever; exit so the orchestrator restarts us.
        log.error(
            "a batch still stuck in the model, or a stage stuck on a pool thread, %.0f s after the transports "
            "stopped; exiting without it",
            model_grace_s,
        )
        logging.shutdown()
        os._exit(1)
    stop_task.cancel()
    log.info("stopped")
    return exit_code
