"""What the page may send the studio: each websocket message at most MAX_MESSAGE_BYTES, and a message that is
too large or malformed ends that page's connection with one line in the log and the page, the server up.

viser accepts messages of up to 50 MiB (its `client.get_render` replies carry images; the studio asks for
none) and lets a message it cannot decode end the connection with a traceback in the terminal. The studio's
pages send clicks, camera moves and control values, a few hundred bytes each, so a far smaller limit costs
nothing. viser takes no option for either, so `limited_serving` wraps the websockets server it starts (the
call happens inside `viser.ViserServer()`, which returns once the port is bound): every connection gets the
smaller limit and a handler that turns a refused or failed connection into `on_refused(line)`.
HTTP requests (the client's files) are websockets' own: a request with a body or headers past its limits
(8 KiB a line, 128 headers) is answered 400 and closed.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
from collections.abc import Callable, Iterator

log = logging.getLogger(__name__)

MAX_MESSAGE_BYTES = 1 << 20
"""Largest websocket message from the page (bytes); the page's own are under a kilobyte."""

_patch_lock = threading.Lock()


def _size(n: int) -> str:
    return f"{n / (1 << 20):g} MiB" if n >= 1 << 20 else f"{n} bytes"


def _refusal(connection, error: BaseException | None, limit: int) -> str | None:
    """The line for a connection that ended on a refused or malformed message, else None (a page closed)."""
    from websockets.frames import CloseCode

    sent = getattr(connection.protocol, "close_sent", None)
    who = "a page"
    try:
        who = f"the page at {connection.remote_address[0]}"
    except (TypeError, IndexError, AttributeError):
        pass
    if sent is not None and sent.code == CloseCode.MESSAGE_TOO_BIG:
        return f"refused a message from {who} larger than {_size(limit)} (the page reconnects)"
    if error is not None:
        detail = " ".join(str(error).split())[:200]
        return f"dropped a malformed message from {who}: {type(error).__name__}{': ' + detail if detail else ''}"
    return None


def _limited_handler(handler, limit: int, on_refused: Callable[[str], None]):
    async def handle(connection):
        error = None
        try:
            await handler(connection)
        except Exception as e:  # noqa: BLE001 - one page's bad message must not reach the terminal as a traceback
            error = e
            log.debug("studio connection failed", exc_info=True)
        line = _refusal(connection, error, limit)
        if line is not None:
            on_refused(line)
        if error is not None:
            await connection.close(1003, "malformed message")

    return handle


@contextlib.contextmanager
def limited_serving(on_refused: Callable[[str], None], limit: int = MAX_MESSAGE_BYTES) -> Iterator[None]:
    """While this is open, websockets servers started in this process take messages of at most `limit` bytes
    and report refused or malformed messages to `on_refused` (one line); open it around `viser.ViserServer()`."""
    import websockets.asyncio.server as wserver

    with _patch_lock:
        serve = wserver.serve

        @functools.wraps(serve)
        def limited(handler, *args, **kwargs):
            kwargs["max_size"] = limit
            return serve(_limited_handler(handler, limit, on_refused), *args, **kwargs)

        wserver.serve = limited
        try:
            yield
        finally:
            wserver.serve = serve
