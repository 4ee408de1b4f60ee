"""A request body limit, so an absurd upload is refused (413) before anyone parses it."""

from __future__ import annotations

import json

from service.api.errors import BodyTooLarge


class BodyLimit:
    """Pure ASGI middleware: refuses bodies over `max_bytes` by Content-Length, or while
    streaming (then the route's handler raises BodyTooLarge, answered 413)."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_bytes):
            return await self._refuse(send)
        received = 0

        async def limited_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise BodyTooLarge(self.max_bytes)
            return message

        await self.app(scope, limited_receive, send)

    async def _refuse(self, send) -> None:
        body = json.dumps({"detail": [{"loc": ["body"], "msg": f"request body exceeds {self.max_bytes} bytes",
                                       "type": "body_too_large"}]}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})
