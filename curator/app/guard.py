"""A small ASGI guard in front of the app: what a page on another site must not be able to do.

- **DNS rebinding**: a request whose `Host` is not a name this server answers to (the bound
  address, `localhost`, `127.0.0.1`, `[::1]`, or a name given with `--allowed-host`) is refused,
  so a foreign page that points its own domain at 127.0.0.1 cannot read or drive the app.
- **Cross-site requests**: a state-changing request (anything but GET/HEAD/OPTIONS, and every
  websocket) that carries an `Origin` other than the request's own host is refused.
- **Password guessing**: failed logins are counted per client address; after `limit` failures
  within `window_s` seconds the next attempts are answered 429 until the window has passed.

It runs before Gradio sees the request and costs a dictionary lookup per request.
"""

from __future__ import annotations

import time
from collections import defaultdict, deque
from collections.abc import Iterable
from urllib.parse import urlsplit

SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
LOCAL_NAMES = {"localhost", "127.0.0.1", "::1"}
LOGIN_PATHS = {"/login", "/login/"}


def host_name(host: str) -> str:
    """The name part of a Host header: `[::1]:7860` -> `::1`, `Example.org:80` -> `example.org`."""
    host = host.strip().lower()
    if host.startswith("["):
        return host[1 : host.find("]")] if "]" in host else host
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def allowed_names(bound: str, extra: Iterable[str] = ()) -> set[str]:
    """The Host names a server bound to `bound` answers to."""
    names = set(LOCAL_NAMES) | {host_name(h) for h in extra if h}
    if bound not in ("0.0.0.0", "::", ""):
        names.add(host_name(bound))
    return names


class RequestGuard:
    """ASGI middleware implementing the checks in the module docstring."""

    def __init__(self, app, allowed: set[str], limit: int = 5, window_s: float = 60.0):
        self.app, self.allowed = app, allowed
        self.limit, self.window_s = limit, window_s
        self.failures: dict[str, deque] = defaultdict(deque)

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        headers = {
            k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])
        }
        host = headers.get("host", "")
        if host_name(host) not in self.allowed:
            return await _refuse(
                scope, send, 403, f"host {host!r} is not served here (see `serve --allowed-host`)"
            )
        method = scope.get("method", "GET")
        origin = headers.get("origin")
        unsafe = scope["type"] == "websocket" or method not in SAFE_METHODS
        if (
            origin is not None
            and unsafe
            and (origin == "null" or urlsplit(origin).netloc.lower() != host.lower())
        ):
            return await _refuse(scope, send, 403, "cross-site request refused")
        if scope["type"] == "http" and method == "POST" and scope.get("path") in LOGIN_PATHS:
            return await self._login(scope, receive, send)
        return await self.app(scope, receive, send)

    async def _login(self, scope, receive, send):
        client = (scope.get("client") or ("?",))[0]
        recent = self.failures[client]
        now = time.monotonic()
        while recent and now - recent[0] > self.window_s:
            recent.popleft()
        if len(recent) >= self.limit:
            wait = int(self.window_s - (now - recent[0])) + 1
            return await _refuse(
                scope,
                send,
                429,
                f"too many failed logins; retry in {wait} s",
                [(b"retry-after", str(wait).encode())],
            )
        status = {}

        async def watch(message):
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        await self.app(scope, receive, watch)
        if status.get("code", 500) >= 400:
            recent.append(time.monotonic())
        else:
            recent.clear()


async def _refuse(scope, send, code: int, text: str, headers: list | None = None) -> None:
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008})
        return
    body = text.encode()
    await send(
        {
            "type": "http.response.start",
            "status": code,
            "headers": [
                (b"content-type", b"text/plain; charset=utf-8"),
                (b"content-length", str(len(body)).encode()),
                *(headers or []),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})
