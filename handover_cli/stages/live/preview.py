"""`predict --preview PORT`: the annotated live frames as an MJPEG page on 127.0.0.1 (OpenCV here is headless,
so the browser is the window). Only the newest frame is kept; a slow viewer skips frames, it never slows
the pipeline. Only this machine's pages see the camera: a foreign `Host` (DNS rebinding), a foreign `Origin` or a
cross-site fetch gets 403 (`handover_cli.loopback`, shared with the labeller)."""

from __future__ import annotations

import threading
from email.message import Message
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

from handover_cli.errors import OutputError
from handover_cli.loopback import HOST, foreign_host, foreign_origin

BOUNDARY = "handover-frame"
PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>handover live</title>
<style>body{margin:0;background:#111;color:#ddd;font:14px sans-serif}img{display:block;max-width:100vw;
max-height:96vh;margin:auto}p{text-align:center;margin:4px}</style></head>
<body><img id="live" src="/stream.mjpg" alt="live frames"><p>handover predict: live preview</p></body></html>
"""


class Preview:
    """Serves `/` (the page), `/stream.mjpg` (multipart/x-mixed-replace JPEGs) and `/frame.jpg` (the newest)."""

    def __init__(self, port: int, quality: int = 80):
        self.quality = quality
        self._jpeg: bytes | None = None
        self._serial = 0
        self._changed = threading.Condition()
        self._closing = False
        try:
            self.server = ThreadingHTTPServer((HOST, port), _handler(self))
        except OSError as err:
            raise OutputError(
                f"--preview {port}: cannot listen on {HOST}:{port} ({err.strerror}); choose another port"
            ) from err
        self.server.daemon_threads = True
        self._thread = threading.Thread(target=self.server.serve_forever, args=(0.1,), name="preview", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server.server_address[1]}/"

    def start(self) -> Preview:
        self._thread.start()
        return self

    def show(self, rgb: np.ndarray) -> None:
        ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if ok:
            with self._changed:
                self._jpeg, self._serial = data.tobytes(), self._serial + 1
                self._changed.notify_all()

    def newest(self, after: int, timeout: float = 0.5) -> tuple[int, bytes | None]:
        """The newest JPEG once there is one newer than serial `after` (or the timeout passed)."""
        with self._changed:
            self._changed.wait_for(lambda: self._serial > after or self._closing, timeout)
            return self._serial, self._jpeg

    @property
    def closing(self) -> bool:
        return self._closing

    def close(self) -> None:
        with self._changed:
            self._closing = True
            self._changed.notify_all()
        self.server.shutdown()
        self.server.server_close()


def _refusal(headers: Message) -> str | None:
    """Why another site's page may not have this request answered, or None."""
    host = foreign_host(headers, HOST)
    if host is not None:
        return f"Host {host!r} is not this preview"
    origin = foreign_origin(headers)
    if origin is not None:
        return f"requests from {origin} are not answered"
    if (headers.get("Sec-Fetch-Site") or "").strip().lower() == "cross-site":
        return "the camera is not shown to other sites"
    return None


def _handler(preview: Preview) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args) -> None:  # stderr is for the pipeline's notices
            pass

        def do_GET(self) -> None:
            path = self.path.split("?", 1)[0]
            refused = _refusal(self.headers)
            if refused is not None:
                self._send(HTTPStatus.FORBIDDEN, "text/plain", f"{refused}; open {preview.url}\n".encode())
            elif path == "/":
                self._send(HTTPStatus.OK, "text/html; charset=utf-8", PAGE.encode())
            elif path == "/frame.jpg":
                _, jpeg = preview.newest(-1, 0)
                if jpeg is None:
                    self._send(HTTPStatus.SERVICE_UNAVAILABLE, "text/plain", b"no frame yet\n")
                else:
                    self._send(HTTPStatus.OK, "image/jpeg", jpeg)
            elif path == "/stream.mjpg":
                self._stream()
            else:
                self._send(HTTPStatus.NOT_FOUND, "text/plain", b"not found\n")

        def _send(self, status: HTTPStatus, kind: str, body: bytes) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def _stream(self) -> None:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            serial = 0
            try:
                while not preview.closing:
                    newer, jpeg = preview.newest(serial)
                    if jpeg is None or newer == serial:
                        continue
                    serial = newer
                    head = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {len(jpeg)}\r\n\r\n"
                    self.wfile.write(head.encode() + jpeg + b"\r\n")
                    self.wfile.flush()
            except (BrokenPipeError, ConnectionResetError):
                pass  # the viewer went away

    return Handler
