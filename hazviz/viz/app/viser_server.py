"""The viser server of the app: started with a timeout, and driven only by same-origin browsers that
know the session token.

viser 1.1 accepts every websocket client, and the panel can write files, so any local process, or a
web page open in the user's browser, could otherwise set a path and press "save params". Two checks,
as Jupyter does:

- the ``Origin`` header must name the host the page was served from (``Host``); a browser always
  sends it, so another site's page is refused even when it guesses the port;
- the websocket path must carry the per-session token printed only on the user's console; a local
  process can forge ``Origin`` but cannot read the token.

viser's stock client takes its websocket URL from the page's ``?websocket=`` parameter (it keeps the
path), so :func:`panel_url` gives a URL whose websocket path is the token.

viser offers no handshake hook: the check runs as the first connect callback of viser's websocket
layer, before viser builds a client handle and before any message from the client is read or any
state is sent to it. A refused client is dropped with close code 1008 (policy violation).
"""

from __future__ import annotations

import hmac
import logging
import secrets
import threading
import time
from typing import Any
from urllib.parse import urlsplit

from hazviz.errors import ServerError

log = logging.getLogger(__name__)
POLICY_VIOLATION = 1008


class RefusedClient(Exception):
    """A websocket client failed the origin or token check; the message says which."""


def new_token() -> str:
    return secrets.token_urlsafe(24)


def same_origin(origin: str | None, host: str | None) -> bool:
    """True when ``origin`` (``scheme://host[:port]``) names the ``Host`` the request was sent to."""
    if not origin or not host:
        return False
    parts = urlsplit(origin)
    return parts.scheme in ("http", "https") and parts.netloc.lower() == host.lower()


def check_request(headers: Any, path: str, token: str | None) -> None:
    """Raise :class:`RefusedClient` unless the handshake comes from the served origin with ``token``.

    Args:
        headers: the handshake's HTTP headers (``Origin``, ``Host``).
        path: the request path, e.g. ``/TOKEN``; the query is ignored.
        token: the session token, or None to check the origin only.
    """
    origin, host = headers.get("Origin"), headers.get("Host")
    if not same_origin(origin, host):
        raise RefusedClient(f"origin {origin!r} is not the panel's own (http://{host})")
    if token is not None:
        given = path.partition("?")[0].strip("/")
        if not hmac.compare_digest(given.encode(), token.encode()):
            raise RefusedClient("missing or wrong session token")


class _QuietRefusals(logging.Filter):
    """A refused client is expected traffic, not a server failure: no traceback on the console."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], RefusedClient))


def guard(server: Any, token: str | None) -> None:
    """Refuse every websocket client of the viser ``server`` that fails :func:`check_request`.

    Clients connected before the call are not checked: :func:`start_viser` drops them.
    """
    infra = server._websock_server
    last_warned = [0.0]  # a refused browser tab retries every second: warn once per minute

    async def check(connection: Any) -> None:
        client_id = connection.client_id
        ws = infra._live_connections.get(client_id)
        try:
            if ws is None:
                raise RefusedClient("no handshake to check")
            check_request(ws.request.headers, ws.request.path, token)
        except RefusedClient as exc:
            # Raising stops viser's handler before its message loop starts, so nothing the client
            # sent is read; drop the state viser registered for it, since its teardown never runs.
            infra._client_state_from_id.pop(client_id, None)
            infra._live_connections.pop(client_id, None)
            if time.monotonic() - last_warned[0] > 60:
                last_warned[0] = time.monotonic()
                log.warning("viser panel: refused a client: %s", exc)
            if ws is not None:  # says why before the handler's failure would close with 1011
                await ws.close(POLICY_VIOLATION, str(exc)[:120])
            raise

    infra._client_connect_cb.insert(0, check)  # before viser's own callback builds a client handle
    logging.getLogger("websockets.server").addFilter(_QuietRefusals())


def panel_url(host: str, port: int, token: str | None) -> str:
    """The URL to open: the page, with its websocket pointed at the token path."""
    base = f"http://{host}:{port}"
    return f"{base}/?websocket=ws://{host}:{port}/{token}" if token else base


def start_viser(host: str, port: int, token: str | None, timeout: float = 15.0) -> Any:
    """Start a :class:`viser.ViserServer` on ``host``/``port`` (viser takes the next port when it is
    busy; 0 takes any free one), guarded by :func:`guard`; ``ServerError`` when it is not up within ``timeout`` seconds.

    viser's constructor waits without a timeout for its server thread, which never signals when it
    dies (a port past 65535 after busy ones, say); a helper thread bounds that wait.
    """
    import viser

    if not 0 <= int(port) <= 65535:  # 0: any free port
        raise ServerError(f"viser port {port} is out of range (1-65535)")
    box: dict[str, Any] = {}

    def construct() -> None:
        try:
            box["server"] = viser.ViserServer(host=host, port=port, label="hazviz", verbose=False)
        except BaseException as exc:  # handed to the waiting thread
            box["error"] = exc

    thread = threading.Thread(target=construct, name="hazviz-viser-start", daemon=True)
    thread.start()
    thread.join(timeout)
    if "error" in box:
        raise ServerError(f"viser could not start on {host}:{port}: {box['error']}") from None
    if "server" not in box:
        raise ServerError(f"viser did not start on {host}:{port} within {timeout:.0f} s")
    server = box["server"]
    guard(server, token)
    # A client that connected before the guard was in place met no control yet (the panel is built
    # after this); drop it so that it comes back through the guard.
    server._websock_server.disconnect_all_clients()
    return server
