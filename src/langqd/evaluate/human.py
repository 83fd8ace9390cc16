"""Human scoring of trajectory/prompt pairs in a local web page (the judge calibration of SPEC section 7).

Everything for a human study, in one place:

* :class:`ScoringItem`: one pair to score (a prompt and the trajectory that should follow it).
* :class:`ScoringSession`: the items, each rater's seeded order and the append-only scores file
  (a restart on the same file resumes where each rater stopped).
* :func:`serve_scoring` / :class:`ScoringServer`: the page on a loopback address, one item at a
  time, scored 0..10 with a button or a key; every score is fsynced before the page hears back.
* :func:`read_scores` / :class:`HumanScores` / :class:`ScoreRecord` / :data:`HUMAN_SCORES_FORMAT`:
  the scores file read back for the agreement metrics (a later score of the same rater for the
  same item replaces the earlier one).
* :func:`render_trajectory` and :func:`encode_png`: the maze with a path drawn on it, as an
  array and as PNG bytes.

These names moved here from :mod:`langqd.evaluate`, where they still resolve for one release
with a :class:`DeprecationWarning`.

The scoring server lives here; the records (``_human``), the session (``_scoring_session``) and
the PNG encoder (``_png``) are private modules beside it, which the server imports.
:func:`serve_scoring` serves a :class:`ScoringSession` with the standard library's
``http.server`` in a background thread and returns a :class:`ScoringServer`. Each rater types a
name, then sees one item at a time (the maze with the path drawn, its start and end marked, and
the prompt) and scores it 0..10 with a button or a key. The page itself is
``scoring_page.html``, shipped beside this module as package data.

HTTP API (what the page's script calls; every answer is JSON except the page and the images):

* ``GET /``: the page (HTML with inline CSS and JS).
* ``GET /api/next?rater=NAME[&after=ITEM_ID]``: the first item of the rater's seeded order that
  they have not scored (``after``: the first one after that item, wrapping round, to skip it).
* ``GET /api/item?rater=NAME&item_id=ITEM_ID``: one given item (to go back to it).
* ``GET /api/image/ITEM_ID.png``: the maze with the item's path.
* ``POST /api/score`` with ``{"rater": ..., "item_id": ..., "score": 0..10}``.
* ``GET /api/progress[?rater=NAME]``: how many items each rater has scored.
"""

from __future__ import annotations

import functools
import ipaddress
import json
import logging
import signal
import socket
import socketserver
import threading
import time
import weakref
from collections.abc import Mapping
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, quote, unquote, urlsplit

from langqd._core._validate import is_int
from langqd.envs._render_paths import render_trajectory
from langqd.errors import ConfigError, InputError
from langqd.evaluate._human import (
    _MAX_NAME,
    HUMAN_SCORES_FORMAT,
    HumanScores,
    ScoreRecord,
    ScoringItem,
    _check_text,
    read_scores,
)
from langqd.evaluate._png import encode_png
from langqd.evaluate._scoring_session import ScoringSession

__all__ = [
    "HUMAN_SCORES_FORMAT",
    "HumanScores",
    "ScoreRecord",
    "ScoringItem",
    "ScoringServer",
    "ScoringSession",
    "encode_png",
    "read_scores",
    "render_trajectory",
    "serve_scoring",
]

_logger = logging.getLogger(__name__)

_MAX_BODY = 64 * 1024
_STOP_POLL_S = 0.1  # ScoringServer.wait: how often it looks for a stop signal or a closed server
_PAGE_FILE = "scoring_page.html"

_served: weakref.WeakSet[ScoringSession] = weakref.WeakSet()  # sessions with a running server
_served_lock = threading.Lock()


@functools.cache
def _page_html() -> str:
    """The scoring page (``scoring_page.html``, package data of ``langqd.evaluate``), read once."""
    return resources.files("langqd.evaluate").joinpath(_PAGE_FILE).read_text(encoding="utf-8")


def _is_served(session: ScoringSession) -> bool:
    """Whether a :class:`ScoringServer` is serving ``session`` now."""
    with _served_lock:
        return session in _served


def _claim(session: ScoringSession) -> None:
    """Mark ``session`` as served (one server per session)."""
    with _served_lock:
        _served.add(session)


def _release(session: ScoringSession) -> None:
    """Forget that ``session`` is served (its server closed)."""
    with _served_lock:
        _served.discard(session)


class _HTTPError(Exception):
    """A request refused with ``status`` (answered as JSON ``{"error", "status"}``)."""

    def __init__(self, status: HTTPStatus, message: str) -> None:
        super().__init__(message)
        self.status = status


class _Server(ThreadingHTTPServer):
    """The loopback HTTP server of one session; ``allowed_hosts`` is set once the port is known."""

    daemon_threads = True

    def __init__(self, address: tuple[str, int], family: socket.AddressFamily, session: ScoringSession) -> None:
        self.address_family = family
        self.session = session
        self.allowed_hosts: frozenset[str] = frozenset()
        self.page = _page_html().encode("utf-8")
        super().__init__(address, _Handler)

    def server_bind(self) -> None:
        socketserver.TCPServer.server_bind(self)  # skip HTTPServer's reverse DNS lookup (getfqdn)
        host, port = self.server_address[:2]
        self.server_name, self.server_port = str(host), int(port)

    def handle_error(self, request: object, client_address: object) -> None:
        _logger.debug("scoring server: error while handling a request from %s", client_address, exc_info=True)


class _Handler(BaseHTTPRequestHandler):
    """Answers one connection: the page, the JSON API and the images (see the module docstring)."""

    server_version = "langqd-scoring/1"
    timeout = 30.0  # seconds a silent client may hold a connection
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        _logger.debug("scoring server: %s - %s", self.address_string(), format % args)

    # -- responses -----------------------------------------------------------------------------
    def _send(self, status: HTTPStatus, body: bytes, content_type: str, *, cache: str = "no-store") -> None:
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", cache)
        self.send_header("X-Content-Type-Options", "nosniff")
        if content_type.startswith("text/html"):
            self.send_header(
                "Content-Security-Policy",
                "default-src 'none'; script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src 'self'; "
                "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
            )
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: HTTPStatus, payload: Mapping[str, Any]) -> None:
        body = json.dumps(payload, ensure_ascii=False, allow_nan=False).encode("utf-8")
        self._send(status, body, "application/json; charset=utf-8")

    def do_GET(self) -> None:
        """Serve a GET request."""
        self._dispatch()

    def do_POST(self) -> None:
        """Serve a POST request."""
        self._dispatch()

    def _dispatch(self) -> None:
        try:
            self._check_host()
            url = urlsplit(self.path)
            query = parse_qs(url.query, keep_blank_values=True)
            self._route(url.path, query)
        except _HTTPError as exc:
            self._json(exc.status, {"error": str(exc), "status": int(exc.status)})
        except InputError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc), "status": 400})
        except (BrokenPipeError, ConnectionResetError):  # pragma: no cover - the browser went away
            pass
        except Exception as exc:  # a bug: answer 500 rather than hanging the page
            _logger.exception("scoring server: internal error on %s %s", self.command, self.path)
            self._json(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error: {exc}", "status": 500})

    def _check_host(self) -> None:
        host = self.headers.get("Host")
        if host is not None and host.lower() not in self.server.allowed_hosts:
            raise _HTTPError(
                HTTPStatus.FORBIDDEN, f"unexpected Host header {host!r}: open the page at its loopback URL"
            )

    def _route(self, path: str, query: dict[str, list[str]]) -> None:
        session = self.server.session
        method = self.command
        if path == "/api/score":
            if method != "POST":
                raise _HTTPError(HTTPStatus.METHOD_NOT_ALLOWED, "POST a JSON object {rater, item_id, score} here")
            self._score(session)
            return
        if method != "GET":
            raise _HTTPError(HTTPStatus.METHOD_NOT_ALLOWED, f"{method} is not allowed on {path}; use GET")
        if path in ("/", "/index.html"):
            self._send(HTTPStatus.OK, self.server.page, "text/html; charset=utf-8")
        elif path == "/api/next":
            rater = _param(query, "rater")
            after = _param(query, "after", required=False)
            item = session.next_item(rater, after=after or None)
            self._json(HTTPStatus.OK, _item_answer(session, rater, item))
        elif path == "/api/item":
            rater = _param(query, "rater")
            item = session.item(_param(query, "item_id"))
            self._json(HTTPStatus.OK, _item_answer(session, rater, item))
        elif path.startswith("/api/image/") and path.endswith(".png"):
            item_id = unquote(path[len("/api/image/") : -len(".png")])
            if item_id not in session:
                raise _HTTPError(HTTPStatus.NOT_FOUND, f"no item {item_id!r} in this session")
            self._send(HTTPStatus.OK, session.image_png(item_id), "image/png", cache="private, max-age=3600")
        elif path == "/api/progress":
            rater = _param(query, "rater", required=False)
            answer: dict[str, Any] = {"total": len(session), "raters": session.progress()}
            if rater:
                answer["rater"] = _check_text(rater, "rater", _MAX_NAME)
                answer["scored"] = session.scored(rater)
            self._json(HTTPStatus.OK, answer)
        elif path == "/favicon.ico":
            self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        else:
            raise _HTTPError(HTTPStatus.NOT_FOUND, f"no such page {path!r}; the scoring page is at /")

    def _score(self, session: ScoringSession) -> None:
        content_type = self.headers.get("Content-Type", "")
        if content_type.split(";")[0].strip().lower() != "application/json":
            raise _HTTPError(
                HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the score as JSON (Content-Type: application/json)"
            )
        length_text = self.headers.get("Content-Length")
        if length_text is None or not length_text.isdigit():
            raise _HTTPError(HTTPStatus.LENGTH_REQUIRED, "a Content-Length header is required")
        length = int(length_text)
        if length > _MAX_BODY:
            raise _HTTPError(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, f"the body is over {_MAX_BODY} bytes")
        try:
            body = json.loads(self._read_body(length))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"the body is not JSON ({exc})") from None
        if not isinstance(body, dict):
            raise InputError("the body must be a JSON object {rater, item_id, score}")
        missing = [k for k in ("rater", "item_id", "score") if k not in body]
        if missing:
            raise InputError(f"missing field(s) {missing}: send {{rater, item_id, score}}")
        record = session.record(body["rater"], body["item_id"], body["score"])
        progress = {"scored": session.scored(record.rater), "total": len(session)}
        self._json(HTTPStatus.OK, {"ok": True, "record": record.to_json(), "progress": progress})

    def _read_body(self, length: int) -> bytes:
        """Exactly ``length`` bytes of the request body; _HTTPError 400 if the sender stops short.

        A body cut short (the sender half-closed, or went silent past :attr:`timeout`) is never
        parsed: a prefix can be valid JSON, and a score saved from it was not what was sent.
        The connection is closed after the answer, as the stream's framing is lost.
        """
        try:
            data = self.rfile.read(length)
        except TimeoutError:
            self.close_connection = True
            raise _HTTPError(
                HTTPStatus.REQUEST_TIMEOUT,
                f"the body did not arrive within {self.timeout:g} s (Content-Length {length})",
            ) from None
        if len(data) != length:
            self.close_connection = True
            raise _HTTPError(
                HTTPStatus.BAD_REQUEST,
                f"the body ended after {len(data)} of the {length} bytes of its Content-Length; nothing was saved",
            )
        return data


def _param(query: Mapping[str, list[str]], name: str, *, required: bool = True) -> str:
    """The last value of query parameter ``name`` (``""`` if absent and not ``required``; InputError if required)."""
    values = query.get(name)
    if not values or not values[-1].strip():
        if required:
            raise InputError(f"missing query parameter {name!r}")
        return ""
    return values[-1]


def _item_answer(session: ScoringSession, rater: str, item: ScoringItem | None) -> dict[str, Any]:
    """The JSON answer of ``/api/next`` and ``/api/item``: the item (or ``done``) and the rater's progress."""
    name = _check_text(rater, "rater", _MAX_NAME)
    progress = {"scored": session.scored(name), "total": len(session)}
    if item is None:
        return {"rater": name, "done": True, "item": None, "progress": progress}
    payload = {
        "item_id": item.item_id,
        "prompt": item.prompt,
        "image_url": f"/api/image/{quote(item.item_id, safe='')}.png",
        "target_bd": None if item.target_bd is None else list(item.target_bd),
        "score": session.score_of(name, item.item_id),
        "position": session.order(name).index(item.item_id) + 1,
    }
    return {"rater": name, "done": False, "item": payload, "progress": progress}


def _catch_stop_signals(stop: list[int]) -> dict[int, Any]:
    """Handle SIGINT and SIGTERM by appending the signal to ``stop``; the previous handlers, to restore.

    Only the main thread may set handlers: elsewhere nothing is changed (``{}``) and Ctrl-C
    reaches :meth:`ScoringServer.wait` as Python's KeyboardInterrupt, as before.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}

    def handler(signum: int, frame: object) -> None:
        stop.append(signum)

    previous: dict[int, Any] = {}
    for signum in (signal.SIGINT, signal.SIGTERM):
        previous[signum] = signal.signal(signum, handler)
    return previous


def _loopback(host: str) -> tuple[str, socket.AddressFamily]:
    """The address to bind and its family; ConfigError unless ``host`` is a loopback address."""
    if not isinstance(host, str):
        raise ConfigError(f"host must be a string, got {type(host).__name__}")
    name = host.strip().strip("[]")
    if name.lower() == "localhost":
        return "127.0.0.1", socket.AF_INET
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        ip = None
    if ip is None or not ip.is_loopback:
        raise ConfigError(
            f"refusing to serve the scoring page on {host!r}: only loopback addresses (127.0.0.1, ::1, localhost) are "
            "allowed because the page has no authentication; for a remote rater, forward the port "
            "(e.g. ssh -L 8000:127.0.0.1:8000 host) instead"
        )
    return str(ip), socket.AF_INET6 if ip.version == 6 else socket.AF_INET


class ScoringServer:
    """A running scoring page (see :func:`serve_scoring`): open :attr:`url` in a browser; close it when done.

    Use it as a context manager, or call :meth:`close`, which stops the server thread and
    releases the scores file. :meth:`wait` blocks until Ctrl-C (for a script that only serves).
    """

    def __init__(self, session: ScoringSession, httpd: _Server, thread: threading.Thread) -> None:
        self.session = session
        self._httpd = httpd
        self._thread = thread
        self._closed = False
        host, port = httpd.server_address[:2]
        self.host, self.port = str(host), int(port)

    @property
    def url(self) -> str:
        """The page's address, e.g. ``http://127.0.0.1:8000/``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def wait(self, timeout: float | None = None) -> None:
        """Block until Ctrl-C (SIGINT) or SIGTERM, :meth:`close` from another thread, or ``timeout`` seconds.

        Called in the main thread, it handles SIGINT and SIGTERM itself while it waits (the
        previous handlers come back when it returns): a SIGINT stops the wait even when the
        process inherited it ignored (a shell's background job, ``cmd &`` in a script, where
        Python raises no KeyboardInterrupt), and a SIGTERM (``kill``) stops it as cleanly.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        stop: list[int] = []
        previous = _catch_stop_signals(stop)
        try:
            while self._thread.is_alive() and not stop:
                left = _STOP_POLL_S if deadline is None else min(_STOP_POLL_S, deadline - time.monotonic())
                if left <= 0:
                    break
                self._thread.join(left)
        except KeyboardInterrupt:
            stop.append(signal.SIGINT)
        finally:
            for signum, handler in previous.items():  # None: a handler set outside Python
                signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        if stop:
            _logger.info("scoring server: %s, closing", signal.Signals(stop[0]).name)

    def close(self) -> None:
        """Stop serving, close the socket and release the scores file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._thread.join()
        finally:
            _release(self.session)
            self.session.close()

    def __enter__(self) -> ScoringServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"ScoringServer(url={self.url!r}, items={len(self.session)}, closed={self._closed})"


def serve_scoring(session: ScoringSession, *, host: str = "127.0.0.1", port: int = 0) -> ScoringServer:
    """Serve ``session``'s scoring page on a loopback ``host`` in a background thread.

    ``port=0`` picks a free port (read it from :attr:`ScoringServer.url`). Non-loopback hosts
    are refused (ConfigError): the page has no authentication. The scores file is opened and
    locked now, so a second server on the same file fails here rather than at the first score.
    """
    address, family = _loopback(host)
    if not is_int(port) or not 0 <= port <= 65535:
        raise ConfigError(f"port must be an int in 0..65535 (0: any free port), got {port!r}")
    if _is_served(session):
        raise ConfigError("this session is already being served; close that ScoringServer first")
    session.open()
    try:
        httpd = _Server((address, port), family, session)
    except OSError as exc:
        session.close()
        raise ConfigError(f"cannot listen on {address}:{port} ({exc}); choose another port or port=0") from exc
    bound = int(httpd.server_address[1])
    names = {address, "localhost", "127.0.0.1"} if family == socket.AF_INET else {f"[{address}]", "localhost"}
    httpd.allowed_hosts = frozenset(f"{name}:{bound}".lower() for name in names)
    thread = threading.Thread(
        target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, name="langqd-scoring", daemon=True
    )
    _claim(session)
    thread.start()
    server = ScoringServer(session, httpd, thread)
    _logger.info("scoring page at %s (scores go to %s)", server.url, session.scores_path)
    return server
