"""Run the app with uvicorn: in the foreground (``qg serve``) or in a background thread on a socket the
caller bound (tests and benchmarks start the real server on a loopback port this way).

    server, thread = serve_in_thread(app, sock)     # sock = bound_socket("127.0.0.1", 0)
    ...
    stop(server, thread)
"""

from __future__ import annotations

import socket
import threading
import time

import uvicorn


def bound_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); port 0 picks a free one (``sock.getsockname()[1]``)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def make_server(app, *, log_level: str = "warning", access_log: bool = False) -> uvicorn.Server:
    # one process, one event loop (the service holds the scene); h11: the pure-Python HTTP/1.1 parser
    config = uvicorn.Config(app, log_level=log_level, access_log=access_log, http="h11", lifespan="off",
                            timeout_keep_alive=30)
    return uvicorn.Server(config)


def serve_forever(app, sock: socket.socket, **kw) -> None:
    make_server(app, **kw).run(sockets=[sock])


def serve_in_thread(app, sock: socket.socket, *, timeout: float = 30.0) -> tuple[uvicorn.Server, threading.Thread]:
    server = make_server(app)
    t = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, name="qg-serve-http", daemon=True)
    t.start()
    t0 = time.monotonic()
    while not server.started:
        if not t.is_alive() or time.monotonic() - t0 > timeout:
            raise RuntimeError("the HTTP server did not start")
        time.sleep(0.01)
    return server, t


def stop(server: uvicorn.Server, thread: threading.Thread, timeout: float = 10.0) -> None:
    server.should_exit = True
    thread.join(timeout)
