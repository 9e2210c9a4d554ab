"""The browser labeller's HTTP server (standard library only).

Routes: `/` and `/static/*` (the page), `GET /api/frames` (every frame's key and label), `GET /api/frame?key=K`
(one frame's detections), `POST /api/labels` `{"keys": [...], "label": 0|1|null}` (saved at once, under the
store's lock and onto the files as they are then: audit trail, then store), `GET /files/<path>` (the dataset's
frames only, inside its folder, typed by their content, types browsers cannot show as PNG; never to another
site's page).

Every answer the server gives on its own is JSON (`{"error": "..."}` for 4xx; the bodies and answers are
`labels.payloads`); no request can crash it. On a loopback address only a loopback `Host` is answered, and a label
change with a foreign `Origin` is refused (`handover_cli.loopback`, shared with the live preview).
"""

from __future__ import annotations

import errno
import json
import socket
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote

from handover_cli.errors import HandoverError, OutputError
from handover_cli.io.images import DecodeError, browser_image
from handover_cli.labels.book import Assignment, LabelBook, current_user
from handover_cli.labels.payloads import ApiError, LabelRequest, frame_answer, frames_answer, label_request
from handover_cli.loopback import HOST, LABELLER_PORT, foreign_host, foreign_origin, is_loopback

STATIC_DIR = Path(__file__).parent / "static"
STATIC_TYPES = {
    "index.html": "text/html; charset=utf-8",
    "app.js": "text/javascript; charset=utf-8",
    "style.css": "text/css; charset=utf-8",
}
MAX_BODY = 1 << 20  # a label request for every one of 2,500 frames is about 60 KB


class LabellerServer(ThreadingHTTPServer):
    daemon_threads = True
    # socketserver's default backlog of 5 drops connections when a page opens many at once (the filmstrip's images,
    # saves in flight): the dropped ones wait out TCP's retry back-off, seconds each.
    request_queue_size = 64

    def __init__(self, book: LabelBook, address: tuple[str, int], user: str, notice: Callable[[str], None]):
        self.book = book
        self.user = user
        self.notice = notice
        self.lock = threading.Lock()
        self.root = book.root.resolve()
        # The only files served: the dataset's frames (the plan's images, relative to the root).
        self.images = frozenset(entry.image for entry in book.entries if entry.image)
        host = address[0]
        self.address_family = socket.AF_INET6 if ":" in host else socket.AF_INET
        super().__init__(address, LabellerHandler)

    @property
    def port(self) -> int:
        return self.server_address[1]

    @property
    def url(self) -> str:
        host = self.server_address[0]
        return f"http://[{host}]:{self.port}/" if ":" in host else f"http://{host}:{self.port}/"

    @property
    def loopback(self) -> bool:
        return is_loopback(self.server_address[0])

    def fresh_book(self) -> LabelBook:
        """The book, re-read when another process (say `handover label --csv`) wrote the files meanwhile."""
        if self.book.changed_on_disk():
            self.book.reread()
            self.notice("the labels changed on disk; reloaded them")
        return self.book


def make_server(
    book: LabelBook,
    host: str = HOST,
    port: int = LABELLER_PORT,
    user: str | None = None,
    notice: Callable[[str], None] | None = None,
) -> LabellerServer:
    """Bind (port 0 picks a free one); call `.serve_forever()` to answer requests."""
    try:
        return LabellerServer(book, (host, port), user or current_user(), notice or (lambda message: None))
    except OSError as err:
        # An unknown name, or an address of another machine, is the host's fault; the rest (in use, a port below
        # 1024) the port's.
        foreign = isinstance(err, socket.gaierror) or err.errno == errno.EADDRNOTAVAIL
        fix = "--host (a name or address of this machine)" if foreign else "--port (0 picks a free one)"
        raise OutputError(f"cannot listen on {host}:{port} ({err.strerror or err}); choose another {fix}") from err


class LabellerHandler(BaseHTTPRequestHandler):
    server: LabellerServer
    server_version = "handover-labeller"
    sys_version = ""
    protocol_version = "HTTP/1.1"

    # --- plumbing: every answer is JSON or a file, never a traceback ---

    def log_message(self, format, *args) -> None:
        """Requests are not logged; the terminal stays for notices."""

    def send_error(self, code, message=None, explain=None) -> None:
        """http.server's own errors (bad request line, unknown method, oversized headers) as JSON too."""
        if code == HTTPStatus.NOT_IMPLEMENTED:
            code = HTTPStatus.METHOD_NOT_ALLOWED
        self.close_connection = True
        self._json(HTTPStatus(code), {"error": message or HTTPStatus(code).phrase}, {"Allow": "GET, HEAD, POST"})

    def _json(self, status: HTTPStatus, payload, headers: dict[str, str] | None = None) -> None:
        body = json.dumps(payload).encode("utf-8")
        self._send(status, body, "application/json", headers)

    def _send(self, status: HTTPStatus, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Cache-Control", "no-cache")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _dispatch(self, routes: dict[str, Callable[[dict], None]], prefix_routes: dict[str, Callable[[str], None]]):
        try:
            self._check_host()
            raw_path, _, raw_query = self.path.partition("?")
            if raw_path in routes:
                routes[raw_path](parse_qs(raw_query, keep_blank_values=True))
                return
            for prefix, handler in prefix_routes.items():
                if raw_path.startswith(prefix):
                    handler(raw_path[len(prefix) :])
                    return
            if raw_path in _ALL_ROUTES or any(raw_path.startswith(p) for p in _ALL_PREFIXES):
                raise ApiError(
                    HTTPStatus.METHOD_NOT_ALLOWED, f"{self.command} is not allowed on {raw_path}", _allow(raw_path)
                )
            raise ApiError(HTTPStatus.NOT_FOUND, f"no such page: {raw_path}")
        except ApiError as err:
            self._json(err.status, {"error": err.message}, err.headers)
        except HandoverError as err:
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": str(err)})
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True
        except Exception as err:  # the server must keep serving whatever one request did
            self.server.notice(f"labeller: {type(err).__name__}: {err}")
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error ({type(err).__name__})"})

    def _check_host(self) -> None:
        """On loopback, only a loopback Host (a page on another site re-pointing its DNS here gets 403)."""
        host = foreign_host(self.headers, self.server.server_address[0])
        if host is not None:
            raise ApiError(HTTPStatus.FORBIDDEN, f"Host {host!r} is not this labeller; open {self.server.url}")

    # --- methods ---

    def do_GET(self) -> None:
        self._dispatch(
            {"/": self._index, "/api/frames": self._frames, "/api/frame": self._frame},
            {"/static/": self._static, "/files/": self._file},
        )

    do_HEAD = do_GET

    def do_POST(self) -> None:
        self._dispatch({"/api/labels": self._labels}, {})

    def _not_allowed(self) -> None:
        self._dispatch({}, {})

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _not_allowed

    # --- the page ---

    def _index(self, query: dict) -> None:
        self._static("index.html")

    def _static(self, name: str) -> None:
        if name not in STATIC_TYPES:
            raise ApiError(HTTPStatus.NOT_FOUND, f"no such file: /static/{name}")
        self._send(HTTPStatus.OK, (STATIC_DIR / name).read_bytes(), STATIC_TYPES[name])

    # --- the API ---

    def _frames(self, query: dict) -> None:
        with self.server.lock:
            payload = frames_answer(self.server.fresh_book())
        self._json(HTTPStatus.OK, payload)

    def _frame(self, query: dict) -> None:
        keys = query.get("key", [])
        if len(keys) != 1:
            raise ApiError(HTTPStatus.BAD_REQUEST, "give exactly one frame key: /api/frame?key=VIDEO/FRAME")
        with self.server.lock:
            book = self.server.fresh_book()
            if keys[0] not in book.index:
                raise ApiError(HTTPStatus.NOT_FOUND, f"unknown frame key {keys[0]!r}")
            self._json(HTTPStatus.OK, frame_answer(book, keys[0]))

    def _labels(self, query: dict) -> None:
        request = self._label_request()
        with self.server.lock:
            book = self.server.book  # apply() re-reads the files under the store's lock
            unknown = [key for key in request.keys if key not in book.index]
            if unknown:
                raise ApiError(
                    HTTPStatus.BAD_REQUEST, f"unknown frame key{'s' * (len(unknown) > 1)}: {', '.join(unknown[:5])}"
                )
            events = book.apply(
                [Assignment(key, request.label, "browser") for key in request.keys], user=self.server.user
            )
            labels = {key: book.index[key].label for key in request.keys}
        self._json(HTTPStatus.OK, {"changed": len(events), "labels": labels})

    def _label_request(self) -> LabelRequest:
        content_type = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if content_type != "application/json":
            raise ApiError(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the body as Content-Type: application/json")
        origin = foreign_origin(self.headers)
        if origin is not None:
            raise ApiError(HTTPStatus.FORBIDDEN, f"requests from {origin} may not change labels")
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            raise ApiError(HTTPStatus.LENGTH_REQUIRED, "send a Content-Length, not a chunked body")
        length_text = self.headers.get("Content-Length")
        if length_text is None:
            self.close_connection = True
            raise ApiError(HTTPStatus.LENGTH_REQUIRED, "send a Content-Length")
        if not length_text.strip().isdigit():
            self.close_connection = True
            raise ApiError(HTTPStatus.BAD_REQUEST, f"Content-Length {length_text!r} is not a number")
        length = int(length_text)
        if length > MAX_BODY:
            self.close_connection = True  # the body is not read; the connection cannot be reused
            raise ApiError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"body of {length} bytes is over the {MAX_BODY} limit")
        return label_request(self.rfile.read(length))

    # --- images: the dataset's frames, from inside its folder, as images ---

    def _file(self, raw: str) -> None:
        # A page on another site may not even learn whether an image exists (an <img> probe).
        if (self.headers.get("Sec-Fetch-Site") or "").strip().lower() == "cross-site":
            raise ApiError(HTTPStatus.FORBIDDEN, "files are not served to other sites")
        lowered = raw.lower()
        if any(code in lowered for code in ("%2f", "%5c", "%00")):
            raise ApiError(HTTPStatus.NOT_FOUND, "no such file (encoded separators are not accepted)")
        try:
            relative = unquote(raw, errors="strict")
        except UnicodeDecodeError:
            raise ApiError(HTTPStatus.NOT_FOUND, "no such file") from None
        parts = relative.split("/")
        if "\\" in relative or "\x00" in relative or any(part in ("", ".", "..") for part in parts):
            raise ApiError(HTTPStatus.NOT_FOUND, "no such file")
        # Only a frame of the dataset: never the store, its journal or anything else in the folder, whatever its
        # name or whatever a link named like an image points at (a hard link looks like the file itself).
        if relative not in self.server.images:
            raise ApiError(HTTPStatus.NOT_FOUND, "no such image (only the dataset's frames are served)")
        root = self.server.root
        try:
            path = root.joinpath(*parts).resolve(strict=True)
        except (OSError, RuntimeError):
            raise ApiError(HTTPStatus.NOT_FOUND, "no such file") from None
        if not path.is_relative_to(root):
            raise ApiError(HTTPStatus.FORBIDDEN, "outside the dataset folder")
        if not path.is_file():
            raise ApiError(HTTPStatus.NOT_FOUND, "no such file")
        info = path.stat()
        etag = f'"{info.st_mtime_ns:x}-{info.st_size:x}"'
        headers = {"ETag": etag, "Cross-Origin-Resource-Policy": "same-origin"}
        if self.headers.get("If-None-Match") == etag:
            self.send_response(HTTPStatus.NOT_MODIFIED)
            for name, value in headers.items():
                self.send_header(name, value)
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        try:
            kind, body = browser_image(path.read_bytes())
        except DecodeError:  # a frame file replaced by something else (the journal, through a link)
            raise ApiError(HTTPStatus.NOT_FOUND, "no such image (the file is not an image)") from None
        self._send(HTTPStatus.OK, body, kind, headers)


_ALL_ROUTES = {"/": "GET, HEAD", "/api/frames": "GET, HEAD", "/api/frame": "GET, HEAD", "/api/labels": "POST"}
_ALL_PREFIXES = ("/static/", "/files/")


def _allow(raw_path: str) -> dict[str, str]:
    return {"Allow": _ALL_ROUTES.get(raw_path, "GET, HEAD")}
