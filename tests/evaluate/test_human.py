"""Human scoring: the PNG writer, the loopback page and its HTTP API, the scores file and resumption."""

from __future__ import annotations

import json
import os
import shutil
import socket
import struct
import subprocess
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest

from langqd.envs import Trajectory, paper_layout
from langqd.errors import ConfigError, FormatError, InputError
from langqd.evaluate.human import (
    HUMAN_SCORES_FORMAT,
    HumanScores,
    ScoringItem,
    ScoringServer,
    ScoringSession,
    _page_html,
    encode_png,
    read_scores,
    render_trajectory,
    serve_scoring,
)

SCALE = 0.5  # 300 x 300 pictures: fast to draw and encode
_PAGE = _page_html()  # the page as served (scoring_page.html, package data)


def decode_png(data: bytes) -> np.ndarray:
    """A minimal decoder for what encode_png writes (8 bit, filter 0), checking every chunk's CRC."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, []
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert zlib.crc32(kind + body) == crc, kind
        chunks.append((kind, body))
        pos += 12 + length
    assert pos == len(data)
    assert chunks[0][0] == b"IHDR" and chunks[-1] == (b"IEND", b"")
    width, height, depth, color_type, compression, filtering, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (depth, compression, filtering, interlace) == (8, 0, 0, 0)
    channels = {0: 1, 2: 3, 6: 4}[color_type]
    raw = zlib.decompress(b"".join(body for kind, body in chunks if kind == b"IDAT"))
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(height, 1 + width * channels)
    assert np.all(rows[:, 0] == 0)  # filter type None on every row
    image = rows[:, 1:].reshape(height, width, channels)
    return image[:, :, 0] if channels == 1 else image


def make_items(n: int = 3) -> list[ScoringItem]:
    items = []
    for i in range(n):
        t = np.linspace(0.0, 1.0, 50)[:, None]
        start, end = np.array([60.0, 450.0]), np.array([300.0 + 40 * i, 300.0 - 50 * i])
        items.append(ScoringItem(f"case-{i}", f"Go to place number {i}, please.", start + t * (end - start)))
    return items


@pytest.fixture
def session(tmp_path: Path) -> ScoringSession:
    return ScoringSession(make_items(), tmp_path / "scores.jsonl", scale=SCALE)


def score_all(client: httpx.Client, rater: str, value: int, count: int) -> list[str]:
    """Score ``count`` items the way the page does (next, then POST); return their ids in order."""
    seen = []
    for _ in range(count):
        answer = client.get("/api/next", params={"rater": rater}).json()
        assert answer["done"] is False
        item_id = answer["item"]["item_id"]
        posted = client.post("/api/score", json={"rater": rater, "item_id": item_id, "score": value})
        assert posted.status_code == 200, posted.text
        seen.append(item_id)
    return seen


# -- PNG ------------------------------------------------------------------------------------------


def test_encode_png_round_trips_rgb_rgba_and_grey() -> None:
    rng = np.random.default_rng(0)
    for shape in [(7, 5, 3), (4, 9, 4), (6, 3), (1, 1, 3)]:
        image = rng.integers(0, 256, shape, dtype=np.uint8)
        data = encode_png(image)
        np.testing.assert_array_equal(decode_png(data), image)
    assert len(encode_png(np.zeros((64, 64, 3), np.uint8), compression=9)) < 200


def test_encode_png_refuses_bad_input() -> None:
    with pytest.raises(InputError, match="uint8"):
        encode_png(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(InputError, match="shape"):
        encode_png(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InputError, match="rows"):
        encode_png(np.zeros((0, 4, 3), np.uint8))
    with pytest.raises(ConfigError, match="compression"):
        encode_png(np.zeros((4, 4, 3), np.uint8), compression=10)


def test_render_trajectory_marks_start_end_and_target() -> None:
    layout = paper_layout()
    positions = np.array([[60.0, 450.0], [300.0, 300.0]])
    img = render_trajectory(layout, positions, target_bd=(450.0, 450.0))
    assert img.shape == (600, 600, 3) and img.dtype == np.uint8
    assert tuple(img[450, 60]) == (30, 160, 70)  # green start disc
    assert tuple(img[300, 300]) == (215, 40, 40)  # red end diamond
    assert tuple(img[450, 450 + 10]) == (200, 0, 200)  # magenta target ring ...
    assert tuple(img[450, 450]) != (200, 0, 200)  # ... hollow
    mid = img[375, 180].astype(int)  # the middle of the straight path: between blue and red
    assert mid[0] > 80 and mid[2] > 80 and mid[1] < 80
    plain = render_trajectory(layout, positions, scale=SCALE)
    assert plain.shape == (300, 300, 3)
    with pytest.raises(InputError, match="positions"):
        render_trajectory(layout, np.array([[np.nan, 1.0]]))


# -- items and sessions -------------------------------------------------------------------------


def test_scoring_item_accepts_trajectories_and_arrays() -> None:
    poses = np.column_stack([np.linspace(60, 200, 10), np.linspace(450, 300, 10), np.zeros(10)])
    traj = Trajectory(np.zeros((10, 5)), np.zeros((10, 2)), poses)
    from_traj = ScoringItem("a", "go north", traj, target_bd=np.array([200.0, 300.0]))
    from_poses = ScoringItem("b", "go north", poses)
    np.testing.assert_array_equal(from_traj.positions, poses[:, :2])
    np.testing.assert_array_equal(from_poses.positions, poses[:, :2])
    assert from_traj.target_bd == (200.0, 300.0) and not from_traj.positions.flags.writeable
    for bad in (np.zeros((0, 2)), np.zeros((5, 4)), np.full((3, 2), np.nan)):
        with pytest.raises(InputError, match="item 'x'"):
            ScoringItem("x", "p", bad)
    with pytest.raises(InputError, match="prompt"):
        ScoringItem("x", "  ", poses)
    with pytest.raises(InputError, match="item_id"):
        ScoringItem("", "p", poses)
    with pytest.raises(InputError, match="target_bd"):
        ScoringItem("x", "p", poses, target_bd=(1.0, 2.0, 3.0))


def test_session_validates_items(tmp_path: Path) -> None:
    items = make_items(2)
    with pytest.raises(ConfigError, match="unique"):
        ScoringSession([items[0], items[1], items[0]], tmp_path / "s.jsonl")
    with pytest.raises(ConfigError, match="at least one"):
        ScoringSession([], tmp_path / "s.jsonl")
    other = Trajectory(np.zeros((2, 5)), np.zeros((2, 2)), np.full((2, 3), 100.0), layout_name="maze-7")
    with pytest.raises(ConfigError, match="layout"):
        ScoringSession([ScoringItem("a", "p", other)], tmp_path / "s.jsonl")
    with pytest.raises(ConfigError, match="shuffle_seed"):
        ScoringSession(items, tmp_path / "s.jsonl", shuffle_seed=-1)
    with pytest.raises(ConfigError, match="scale"):
        ScoringSession(items, tmp_path / "s.jsonl", scale=0.0)


def test_orders_are_seeded_per_rater_and_skip_wraps_round(tmp_path: Path) -> None:
    items = make_items(8)
    ids = [item.item_id for item in items]
    a = ScoringSession(items, tmp_path / "a.jsonl", shuffle_seed=3)
    b = ScoringSession(items, tmp_path / "b.jsonl", shuffle_seed=3)
    assert a.order("alice") == b.order("alice") and sorted(a.order("alice")) == sorted(ids)
    assert a.order("alice") != a.order("bob")
    assert ScoringSession(items, tmp_path / "c.jsonl", shuffle_seed=None).order("alice") == tuple(ids)
    order = a.order("alice")
    skipped = a.next_item("alice")
    assert skipped is not None and skipped.item_id == order[0]
    after = a.next_item("alice", after=order[0])
    assert after is not None and after.item_id == order[1]
    for item_id in order[1:]:
        a.record("alice", item_id, 5)
    last = a.next_item("alice", after=order[0])  # the skipped item comes back once the others are scored
    assert last is not None and last.item_id == order[0]
    a.record(" alice ", order[0], 6)  # names are stripped
    assert a.next_item("alice") is None and a.scored("alice") == 8 and a.progress() == {"alice": 8}
    a.close()


# -- the page and its HTTP API -----------------------------------------------------------------


def test_page_references_the_api_it_calls(session: ScoringSession) -> None:
    with serve_scoring(session) as server, httpx.Client(base_url=server.url) as client:
        page = client.get("/")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "default-src 'none'" in page.headers["content-security-policy"]
        html = page.text
        for endpoint in ('"/api/next?"', '"/api/item?"', '"/api/score"'):
            assert endpoint in html
        assert "image_url" in html and "progress.scored" in html
        assert client.get("/api/progress").json() == {"total": 3, "raters": {}}
        assert client.get("/favicon.ico").status_code == 204


def test_two_raters_score_and_a_restart_resumes(tmp_path: Path) -> None:
    path = tmp_path / "scores.jsonl"
    items = make_items(4)
    with serve_scoring(ScoringSession(items, path, scale=SCALE, shuffle_seed=None)) as server:
        assert server.url.startswith("http://127.0.0.1:") and server.port > 0
        with httpx.Client(base_url=server.url) as client:
            first = client.get("/api/next", params={"rater": "alice"}).json()
            assert first["progress"] == {"scored": 0, "total": 4} and first["item"]["position"] == 1
            image = client.get(first["item"]["image_url"])
            assert image.headers["content-type"] == "image/png"
            assert decode_png(image.content).shape == (300, 300, 3)
            alice = score_all(client, "alice", 7, 2)
            assert alice == ["case-0", "case-1"]  # shuffle_seed=None: the given order
            assert score_all(client, "bob", 3, 1) == ["case-0"]
            again = client.post("/api/score", json={"rater": "alice", "item_id": alice[0], "score": 9}).json()
            assert again["ok"] is True and again["progress"] == {"scored": 2, "total": 4}
            assert client.get("/api/progress", params={"rater": "alice"}).json() == {
                "total": 4,
                "raters": {"alice": 2, "bob": 1},
                "rater": "alice",
                "scored": 2,
            }
            back = client.get("/api/item", params={"rater": "alice", "item_id": alice[0]}).json()
            assert back["item"]["score"] == 9  # the page highlights the current score when going back
    assert server.closed
    # restart on the same file: each rater continues where they stopped
    with (
        serve_scoring(ScoringSession(items, path, scale=SCALE, shuffle_seed=None)) as server,
        httpx.Client(base_url=server.url) as client,
    ):
        resumed = client.get("/api/next", params={"rater": "alice"}).json()
        assert resumed["progress"] == {"scored": 2, "total": 4}
        assert resumed["item"]["item_id"] == "case-2"
        assert score_all(client, "alice", 4, 2) == ["case-2", "case-3"]
        assert client.get("/api/next", params={"rater": "alice"}).json() == {
            "rater": "alice",
            "done": True,
            "item": None,
            "progress": {"scored": 4, "total": 4},
        }
        assert client.get("/api/next", params={"rater": "bob"}).json()["progress"]["scored"] == 1
    scores = read_scores(path)
    assert scores.raters == ("alice", "bob") and len(scores) == 4 and scores.n_scores == 5
    assert scores.scores["case-0"] == {"alice": 9, "bob": 3}  # alice's later 9 replaced her 7
    assert scores.for_rater("alice") == {"case-0": 9, "case-1": 7, "case-2": 4, "case-3": 4}
    assert scores.mean_normalised() == pytest.approx({"case-0": 0.6, "case-1": 0.7, "case-2": 0.4, "case-3": 0.4})
    assert scores.mean_normalised(min_raters=2) == pytest.approx({"case-0": 0.6})
    lines = [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]
    assert lines[0]["format"] == HUMAN_SCORES_FORMAT and lines[0]["version"] == 1
    assert len(lines) == 1 + 6 and all({"rater", "item_id", "score", "time"} <= set(line) for line in lines[1:])
    assert lines[1]["time"].endswith("+00:00")


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ({"rater": "alice", "item_id": "case-0", "score": 11}, "0 to 10"),
        ({"rater": "alice", "item_id": "case-0", "score": -1}, "0 to 10"),
        ({"rater": "alice", "item_id": "case-0", "score": 7.5}, "integer"),
        ({"rater": "alice", "item_id": "case-0", "score": "7"}, "integer"),
        ({"rater": "alice", "item_id": "case-0", "score": True}, "integer"),
        ({"rater": "alice", "item_id": "case-99", "score": 5}, "unknown item_id"),
        ({"item_id": "case-0", "score": 5}, "missing field"),
        ({"rater": "  ", "item_id": "case-0", "score": 5}, "rater"),
        ({"rater": "x" * 65, "item_id": "case-0", "score": 5}, "rater"),
        ([1, 2], "JSON object"),
    ],
)
def test_bad_scores_are_400_with_a_json_error(session: ScoringSession, body: object, match: str) -> None:
    with serve_scoring(session) as server, httpx.Client(base_url=server.url) as client:
        answer = client.post("/api/score", json=body)
        assert answer.status_code == 400 and answer.json()["status"] == 400
        assert match in answer.json()["error"]
        assert client.get("/api/progress").json()["raters"] == {}
    assert read_scores(session.scores_path).n_scores == 0


def test_bad_requests_get_json_errors(session: ScoringSession) -> None:
    with serve_scoring(session) as server, httpx.Client(base_url=server.url) as client:
        cases = [
            (client.get("/api/next"), 400, "rater"),
            (client.get("/api/next", params={"rater": ""}), 400, "rater"),
            (client.get("/api/next", params={"rater": "a", "after": "nope"}), 400, "unknown item_id"),
            (client.get("/api/item", params={"rater": "a", "item_id": "nope"}), 400, "unknown item_id"),
            (client.get("/api/item", params={"rater": "a"}), 400, "item_id"),
            (client.get("/api/image/nope.png"), 404, "no item"),
            (client.get("/api/nothing"), 404, "no such page"),
            (client.get("/api/score"), 405, "POST"),
            (client.post("/api/next"), 405, "GET"),
            (
                client.post("/api/score", content=b"{not json", headers={"Content-Type": "application/json"}),
                400,
                "JSON",
            ),
            (client.post("/api/score", content=b"{}", headers={"Content-Type": "text/plain"}), 415, "JSON"),
            (client.get("/", headers={"Host": "evil.example:80"}), 403, "Host"),
        ]
        for response, status, match in cases:
            assert response.status_code == status, (response.request.url, response.text)
            assert response.headers["content-type"].startswith("application/json")
            assert match in response.json()["error"], response.json()
        assert client.get("/", headers={"Host": f"localhost:{server.port}"}).status_code == 200


def _raw_post(port: int, head: bytes, body: bytes) -> bytes:
    """Send ``head`` and ``body`` on a raw loopback socket, half-close it, and return the whole answer."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(head + body)
        sock.shutdown(socket.SHUT_WR)
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


@pytest.mark.parametrize("declared", [100, None])
def test_a_body_shorter_than_its_content_length_is_refused(session: ScoringSession, declared: int | None) -> None:
    body = json.dumps({"rater": "alice", "item_id": "case-0", "score": 5}).encode()
    length = len(body) + 1 if declared is None else declared  # one byte short, or far short (100)
    with serve_scoring(session) as server:
        head = (
            f"POST /api/score HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {length}\r\n\r\n"
        ).encode()
        answer = _raw_post(server.port, head, body)
        status = int(answer.split(b" ", 2)[1])
        assert status == 400, answer
        assert b"Content-Length" in answer
        assert session.progress() == {}
    assert read_scores(session.scores_path).n_scores == 0


def test_a_whole_raw_post_is_saved(session: ScoringSession) -> None:
    body = json.dumps({"rater": "alice", "item_id": "case-0", "score": 5}).encode()
    with serve_scoring(session) as server:
        head = (
            f"POST /api/score HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n\r\n"
        ).encode()
        answer = _raw_post(server.port, head, body)
        assert int(answer.split(b" ", 2)[1]) == 200, answer
    assert read_scores(session.scores_path).n_scores == 1


def test_concurrent_scores_all_land_whole(session: ScoringSession) -> None:
    with serve_scoring(session) as server:

        def rater(name: str) -> None:
            with httpx.Client(base_url=server.url) as client:
                score_all(client, name, 5, 3)

        with ThreadPoolExecutor(4) as pool:
            list(pool.map(rater, [f"r{i}" for i in range(4)]))
    scores = read_scores(session.scores_path)
    assert scores.n_scores == 12 and np.all(scores.matrix() == 5.0)


def test_only_loopback_hosts_are_served(session: ScoringSession) -> None:
    for host in ("0.0.0.0", "192.168.1.10", "example.com", "::"):
        with pytest.raises(ConfigError, match="loopback"):
            serve_scoring(session, host=host)
    with pytest.raises(ConfigError, match="port"):
        serve_scoring(session, port=70000)
    with serve_scoring(session, host="localhost") as server:
        assert server.host == "127.0.0.1"
        with httpx.Client() as client:
            assert client.get(server.url + "api/progress").status_code == 200


def test_ipv6_loopback(session: ScoringSession) -> None:
    if not socket.has_ipv6:
        pytest.skip("no IPv6 on this machine")
    try:
        server = serve_scoring(session, host="::1")
    except ConfigError as exc:
        pytest.skip(f"cannot listen on ::1 here ({exc})")
    with server, httpx.Client() as client:
        assert server.url.startswith("http://[::1]:")
        assert client.get(server.url + "api/next", params={"rater": "v6"}).json()["done"] is False


def test_one_writer_per_scores_file(session: ScoringSession, tmp_path: Path) -> None:
    with serve_scoring(session) as server:
        with pytest.raises(ConfigError, match="already being served"):
            serve_scoring(session)
        twin = ScoringSession(make_items(), session.scores_path, scale=SCALE)
        with pytest.raises(ConfigError, match="another process"):
            serve_scoring(twin)
        assert not server.closed
    server.close()  # idempotent
    with serve_scoring(session):  # the same session can be served again once closed
        pass


def test_torn_last_line_is_ignored_and_repaired(tmp_path: Path) -> None:
    path = tmp_path / "scores.jsonl"
    with ScoringSession(make_items(), path, shuffle_seed=None) as session:
        session.record("alice", "case-0", 8)
        session.record("alice", "case-1", 2)
    with path.open("ab") as f:
        f.write(b'{"item_id":"case-2","rater":"alice","sco')  # a crash in the middle of a write
    assert read_scores(path).for_rater("alice") == {"case-0": 8, "case-1": 2}
    resumed = ScoringSession(make_items(), path, shuffle_seed=None)
    nxt = resumed.next_item("alice")
    assert nxt is not None and nxt.item_id == "case-2"
    resumed.record("alice", "case-2", 10)
    resumed.close()
    assert read_scores(path).for_rater("alice") == {"case-0": 8, "case-1": 2, "case-2": 10}
    assert all(json.loads(line) for line in path.read_text(encoding="utf-8").splitlines())


def test_foreign_or_damaged_files_are_refused(tmp_path: Path) -> None:
    foreign = tmp_path / "other.jsonl"
    foreign.write_text('{"prompt": "hello"}\n', encoding="utf-8")
    with pytest.raises(FormatError, match="not a langqd human scores file"):
        read_scores(foreign)
    with pytest.raises(FormatError):
        ScoringSession(make_items(), foreign)
    assert foreign.read_text(encoding="utf-8") == '{"prompt": "hello"}\n'  # untouched
    damaged = tmp_path / "damaged.jsonl"
    header = json.dumps({"format": HUMAN_SCORES_FORMAT, "version": 1})
    damaged.write_text(header + '\n{"rater": "a", "item_id": "case-0", "score": 12}\n', encoding="utf-8")
    with pytest.raises(FormatError, match="record 2"):
        read_scores(damaged)
    future = tmp_path / "future.jsonl"
    future.write_text(json.dumps({"format": HUMAN_SCORES_FORMAT, "version": 99}) + "\n", encoding="utf-8")
    with pytest.raises(FormatError, match="version"):
        read_scores(future)
    with pytest.raises(ConfigError, match="no scores file"):
        read_scores(tmp_path / "missing.jsonl")


def test_human_scores_tables() -> None:
    scores = HumanScores({"a": {"x": 10, "y": 5}, "b": {"y": 0}, "c": {}})
    assert scores.item_ids == ("a", "b") and scores.raters == ("x", "y") and scores.n_scores == 3
    assert scores.mean_normalised() == {"a": 0.75, "b": 0.0}
    np.testing.assert_array_equal(scores.matrix(), np.array([[10.0, 5.0], [np.nan, 0.0]]))
    np.testing.assert_array_equal(scores.matrix(["b", "zzz"], ["y"]), np.array([[0.0], [np.nan]]))
    with pytest.raises(InputError):
        HumanScores({"a": {"x": 11}})
    with pytest.raises(ConfigError):
        scores.mean_normalised(min_raters=0)
    with pytest.raises(TypeError):
        scores.scores["a"]["x"] = 1  # type: ignore[index]
    assert "raters=2" in repr(scores)


# -- the page's own script, driven for real ----------------------------------------------------

_NODE_DRIVER = r"""
const BASE = process.argv[2];
const realFetch = globalThis.fetch;
globalThis.fetch = (path, options) => realFetch(new URL(path, BASE), options);
globalThis.location = { search: "" };
class El {
  constructor(tag) {
    this.tagName = tag.toUpperCase(); this.listeners = {}; this.children = []; this.dataset = {};
    this.style = {}; this.hidden = false; this.disabled = false; this.textContent = ""; this.value = "";
    this.src = ""; this.classes = new Set();
    const self = this;
    this.classList = { toggle(name, on) { if (on) { self.classes.add(name); } else { self.classes.delete(name); } } };
  }
  addEventListener(type, fn) { (this.listeners[type] = this.listeners[type] || []).push(fn); }
  appendChild(child) { this.children.push(child); return child; }
  focus() {}
  fire(type, extra) {
    for (const fn of this.listeners[type] || []) { fn(Object.assign({ preventDefault() {}, target: this }, extra)); }
  }
}
const registry = new Map();
const doc = new El("document");
doc.getElementById = (id) => { if (!registry.has(id)) { registry.set(id, new El("div")); } return registry.get(id); };
doc.createElement = (tag) => new El(tag);
globalThis.document = doc;
registry.set("login", Object.assign(new El("section"), { hidden: false }));
registry.set("card", Object.assign(new El("section"), { hidden: true }));
registry.set("rater", new El("input"));
"""

_NODE_SCENARIO = r"""
const $ = (id) => document.getElementById(id);
const key = (k) => document.fire("keydown", { key: k, target: { tagName: "BODY" } });
async function until(condition, what) {
  for (let i = 0; i < 500; i += 1) {
    if (condition()) { return; }
    await new Promise((resolve) => setTimeout(resolve, 10));
  }
  throw new Error("timed out waiting for " + what + " (page error: " + $("error").textContent + ")");
}
(async () => {
  $("rater").value = "carol";
  $("login-form").fire("submit", {});
  await until(() => $("progress").textContent === "0 / 3" && $("prompt").textContent !== "", "the first item");
  const first = $("prompt").textContent;
  const firstImage = $("maze").src;
  key("7");
  await until(() => $("progress").textContent === "1 / 3", "the first score");
  const second = $("prompt").textContent;
  $("skip").fire("click", {});
  await until(() => $("prompt").textContent !== second, "skip");
  const third = $("prompt").textContent;
  $("scores").children[10].fire("click", {});
  await until(() => $("progress").textContent === "2 / 3", "the second score");
  await until(() => $("prompt").textContent === second, "the skipped item coming back");
  key("ArrowLeft");
  await until(() => $("prompt").textContent === third, "going back");
  const highlighted = $("scores").children[10].classes.has("current");
  key("t");
  await until(() => $("prompt").textContent === second, "rescoring, then the next item");
  key("0");
  await until(() => !$("done").hidden, "the done screen");
  console.log(JSON.stringify({ first, second, third, firstImage, highlighted,
    progress: $("progress").textContent, error: $("error").textContent }));
  process.exit(0);
})().catch((error) => { console.error(String(error)); process.exit(1); });
"""


def _page_script() -> str:
    start = _PAGE.index("<script>") + len("<script>")
    return _PAGE[start : _PAGE.index("</script>")]


def test_page_script_drives_the_api_in_node(tmp_path: Path) -> None:
    node = shutil.which("node") or shutil.which("nodejs")
    if node is None:
        pytest.skip("Node.js is not installed: the page's script is only checked through its HTTP API")
    script = tmp_path / "page.js"
    script.write_text(_NODE_DRIVER + _page_script() + _NODE_SCENARIO, encoding="utf-8")
    path = tmp_path / "scores.jsonl"
    items = make_items()
    prompts = {item.prompt: item.item_id for item in items}
    with serve_scoring(ScoringSession(items, path, scale=SCALE)) as server:
        proc = subprocess.run([node, str(script), server.url], capture_output=True, text=True, timeout=60, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen["error"] == "" and seen["progress"] == "3 / 3" and seen["highlighted"] is True
    assert seen["firstImage"] == f"/api/image/{prompts[seen['first']]}.png"
    assert read_scores(path).for_rater("carol") == {
        prompts[seen["first"]]: 7,
        prompts[seen["third"]]: 10,
        prompts[seen["second"]]: 0,
    }
    assert [json.loads(line)["score"] for line in path.read_text(encoding="utf-8").splitlines()[1:]] == [7, 10, 10, 0]


CHROMIUM = Path("/usr/bin/chromium")


def require_chromium(chromium: Path = CHROMIUM, *, ci: bool | None = None) -> None:
    """Skip without Debian's chromium; under CI (``CI`` set, as ``.ci/run`` installs it) fail instead."""
    if chromium.exists():
        return
    ci = bool(os.environ.get("CI")) if ci is None else ci
    message = f"Debian's chromium ({chromium}) is not installed"
    if ci:
        pytest.fail(f"{message}, and CI is set: .ci/install-chromium (run by .ci/run) should have installed it")
    pytest.skip(message)


def test_require_chromium_fails_under_ci_and_skips_elsewhere(tmp_path: Path) -> None:
    missing = tmp_path / "no-chromium"
    with pytest.raises(pytest.fail.Exception, match="CI is set"):
        require_chromium(missing, ci=True)
    with pytest.raises(pytest.skip.Exception, match="not installed"):
        require_chromium(missing, ci=False)
    present = tmp_path / "chromium"
    present.touch()
    require_chromium(present, ci=True)  # returns: the test then drives the browser


def test_page_in_headless_chromium(session: ScoringSession, tmp_path: Path) -> None:
    require_chromium()
    with serve_scoring(session) as server:
        proc = subprocess.run(
            [
                str(CHROMIUM),
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                f"--user-data-dir={tmp_path / 'profile'}",
                "--virtual-time-budget=10000",
                "--dump-dom",
                server.url + "?rater=dave",
            ],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    assert proc.returncode == 0, proc.stderr[-2000:]
    first = session.item(session.order("dave")[0])
    assert first.prompt in proc.stdout and "0 / 3" in proc.stdout
    assert f"/api/image/{first.item_id}.png" in proc.stdout


def test_server_repr_and_wait(session: ScoringSession) -> None:
    server = serve_scoring(session)
    assert isinstance(server, ScoringServer) and "closed=False" in repr(server)
    server.wait(timeout=0.05)  # returns: still serving
    assert not server.closed
    server.close()
    server.wait()  # returns at once: the thread has ended
    assert "closed=True" in repr(server) and "ScoringSession(items=3" in repr(session)


def test_item_ids_with_odd_characters_round_trip(tmp_path: Path) -> None:
    positions = np.array([[60.0, 450.0], [100.0, 400.0]])
    odd = ["a/b c", "été?#1", "x%2Fy"]
    session = ScoringSession([ScoringItem(i, "go", positions) for i in odd], tmp_path / "s.jsonl", scale=SCALE)
    with serve_scoring(session) as server, httpx.Client(base_url=server.url) as client:
        for item_id in odd:
            item = client.get("/api/item", params={"rater": "zoë", "item_id": item_id}).json()["item"]
            assert item["item_id"] == item_id
            assert decode_png(client.get(item["image_url"]).content).shape == (300, 300, 3)
            client.post("/api/score", json={"rater": "zoë", "item_id": item_id, "score": 1}).raise_for_status()
    assert read_scores(session.scores_path).for_rater("zoë") == dict.fromkeys(odd, 1)
