"""Network waits with a bound: a probe that needs a gRPC server's first answer, and blocking
calls of native clients waited on so that a timeout or Ctrl-C always gets the caller back.

A TCP connect alone proves little: a server that accepts and never answers (a wedged process, a
port forwarder with nothing behind it) lets rerun's and Ray's own clients wait forever, inside
native code where Ctrl-C is not seen. :func:`probe_grpc` asks for the HTTP/2 handshake that every
gRPC server (rerun's viewer, Ray's GCS) answers at once, within one deadline for connect and
first byte. :func:`bounded_call` runs a native call that may still block on a thread of its own.
"""

from __future__ import annotations

import os
import socket
import ssl
import sys
import threading
import time
from typing import Any, Callable, TypeVar

T = TypeVar("T")

# The client's connection preface (RFC 9113 §3.4) and an empty SETTINGS frame; a server answers
# with a SETTINGS frame of its own: 3 bytes length, then type 0x4.
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
HTTP2_SETTINGS = 0x4
POLL_S = 0.1  # how often a waiting main thread looks up (a Ctrl-C is seen within this)

_abandoned: list[str] = []  # calls left running past their bound: their client cannot be shut down


class NoAnswer(OSError):
    """Nothing (or not a gRPC server) answered at an address; ``str()`` is the reason, one clause."""


def probe_grpc(host: str, port: int, timeout: float, *, tls: bool = False) -> None:
    """Return once a gRPC server at ``host:port`` has answered the HTTP/2 handshake; connect and
    first byte share one deadline of ``timeout`` seconds.

    Raises:
        NoAnswer: refused, unreachable, no answer within ``timeout``, closed without answering, or
            an answer that is not HTTP/2 (the reason says which).
    """
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except TimeoutError:
        raise NoAnswer(f"no connection within {timeout:g} s") from None
    except OSError as exc:
        raise NoAnswer(exc.strerror or str(exc)) from None
    try:
        if tls:
            context = ssl.create_default_context()
            context.check_hostname, context.verify_mode = False, ssl.CERT_NONE  # an answer is all we ask here
            context.set_alpn_protocols(["h2"])
            sock.settimeout(_left(deadline, timeout))
            sock = context.wrap_socket(sock, server_hostname=host)
        sock.settimeout(_left(deadline, timeout))
        sock.sendall(HTTP2_PREFACE)
        head = b""
        while len(head) < 4:
            sock.settimeout(_left(deadline, timeout))
            more = sock.recv(4 - len(head))
            if not more:
                raise NoAnswer("it accepted the connection, then closed it without answering")
            head += more
    except TimeoutError:
        raise NoAnswer(f"it accepted the connection but sent nothing within {timeout:g} s") from None
    except NoAnswer:
        raise
    except (OSError, ssl.SSLError) as exc:
        raise NoAnswer(exc.strerror or str(exc)) from None
    finally:
        sock.close()
    if head[3] != HTTP2_SETTINGS:
        raise NoAnswer(f"it answered {head!r}, which is not a gRPC (HTTP/2) server's greeting")


def _left(deadline: float, timeout: float) -> float:
    left = deadline - time.monotonic()
    if left <= 0:
        raise TimeoutError
    return left


def bounded_call(fn: Callable[[], T], timeout: float, what: str) -> T:
    """``fn()``, run on a daemon thread while the calling thread waits at most ``timeout`` s.

    The wait is in short slices, so Ctrl-C raises KeyboardInterrupt in the caller at once even while
    ``fn`` blocks in native code. A call left behind (timeout or Ctrl-C) is remembered:
    :func:`exit_if_abandoned` then ends the process without the client's own blocking shutdown.

    Raises:
        TimeoutError: ``fn`` did not return within ``timeout`` s.
        KeyboardInterrupt: Ctrl-C while waiting.
        whatever ``fn`` raised.
    """
    done = threading.Event()
    box: dict[str, Any] = {}

    def call() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=call, name=f"hazviz-bounded {what}", daemon=True).start()
    deadline = time.monotonic() + timeout
    try:
        while not done.wait(min(POLL_S, max(deadline - time.monotonic(), 0.0))):
            if time.monotonic() >= deadline:
                abandon(what)
                raise TimeoutError(f"{what}: no result within {timeout:g} s")
    except KeyboardInterrupt:
        abandon(what)
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]


def abandon(what: str) -> None:
    """Note that a client was left with a connection it cannot shut down (``what`` names it)."""
    _abandoned.append(what)


def abandoned() -> list[str]:
    """The bounded calls still blocked past their bound, in order."""
    return list(_abandoned)


def exit_if_abandoned(code: int) -> None:
    """End the process with ``code`` now when a bounded call was left blocked: a client with a
    stuck connection would otherwise block the interpreter's exit forever (rerun's stream flushes
    it at exit without a bound). Returns when nothing was left behind."""
    if not _abandoned:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
