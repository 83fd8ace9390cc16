"""Hostile LLM servers against describe, the LLM judge and the LLM planner: does every run hold?

Run by hand (about half a minute):

    python bench/hostile_llm.py                 # every mode x target, the budgets below
    python bench/hostile_llm.py --modes drip --targets judge

A loopback server (in this process, on 127.0.0.1) speaks the OpenAI wire format and
misbehaves in one **mode** per run:

* ``drip``: the answer arrives one byte every ``--drip-s`` seconds (for at most
  ``--drip-max-s``, then the server hangs up);
* ``surrogate``: the answer holds a lone surrogate (``\\ud800``), which no UTF-8 file can hold;
* ``huge``: the answer is ``--huge-chars`` characters long (5 MB by default);
* ``key_echo``: the server echoes the request's ``Authorization`` header (the API key) in
  its answer;
* ``newline_key``: the server is well-behaved, but the API key variable holds
  ``sk-abc\\nX-Evil: 1`` (a header-injection attempt).

Each mode runs against each **target**: :func:`langqd.llm.describe` (``--n`` synthetic
trajectories), :class:`langqd.evaluate.LLMJudge` (``--n`` judgements) and
:class:`langqd.plan.LLMPlanner` (``--n`` prompts, with a plan cache file). A cell **held**
when the run either completed or ended with a clear one-line ``LangQDError``, within its
request and time budget, with nothing lost (describe: every trajectory settled in the
results log, described or failed), every file written valid UTF-8 and small (no answer
stored whole past the size limit), and the key (in any form: verbatim, escaped,
percent-encoded, base64, the pieces of a key split at its newline) nowhere: not in stderr,
logs, exceptions, results or files. Prints a Markdown table; exits 1 when a cell failed.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import io
import json
import logging
import os
import sys
import tempfile
import threading
import time
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from langqd._core._jsonl import read_jsonl
from langqd.annotate import synthetic_annotations
from langqd.envs import paper_layout
from langqd.errors import LangQDError
from langqd.evaluate import LLMJudge
from langqd.llm import DescribeConfig, OpenAICompatibleBackend, RetryPolicy, describe
from langqd.plan import LLMPlanner

__all__ = ["MODES", "TARGETS", "Budget", "Cell", "main", "run", "run_cell", "table"]

#: The hostile server modes.
MODES = ("drip", "surrogate", "huge", "key_echo", "newline_key")
#: What each mode is run against.
TARGETS = ("describe", "judge", "planner")

KEY_ENV = "LANGQD_HOSTILE_LLM_KEY"
GOOD_KEY = "sk-hostile-Qw7Zr2secretvalue42"
NEWLINE_KEY = "sk-abc\nX-Evil: 1"

_ANSWERS = {
    "describe": "The robot walks past the statue and stops by the sofa.",
    "judge": json.dumps({"reasoning": "It goes where it was asked.", "score": 0.75}),
    "planner": json.dumps(
        {
            "waypoints": [{"kind": "object", "name": "statue", "relation": None, "other": None}],
            "end": {"kind": "object", "name": "sofa", "relation": "north of", "other": None},
            "end_tile": None,
            "stay": False,
            "error": None,
        }
    ),
}


@dataclass(frozen=True)
class Budget:
    """The size of one probe: items per cell, the server's pace, the client's limits, the bounds checked."""

    n: int = 3
    timeout_s: float = 1.0
    attempts: int = 2
    drip_s: float = 0.2
    drip_max_s: float = 4.0
    huge_chars: int = 5_000_000
    max_answer_chars: int = 20_000
    max_seconds: float = 30.0


@dataclass
class Cell:
    """One mode x target result: ``held``, what happened (``outcome``) and why it failed (``problems``)."""

    mode: str
    target: str
    held: bool
    outcome: str
    seconds: float
    requests: int
    problems: list[str] = field(default_factory=list)


# -- the server ------------------------------------------------------------------------------------


class _State:
    def __init__(self, mode: str, target: str, budget: Budget) -> None:
        self.mode, self.target, self.budget = mode, target, budget
        self.requests = 0
        self.lock = threading.Lock()

    def content(self, authorization: str) -> str:
        good = _ANSWERS[self.target]
        if self.mode == "surrogate":
            return good.replace("It goes", "It \ud800 goes") if self.target == "judge" else good + " \ud800"
        if self.mode == "huge":
            return good + " " + "walk " * (self.budget.huge_chars // 5)
        if self.mode == "key_echo":
            return f"{good} (you sent Authorization: {authorization})"
        return good


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    disable_nagle_algorithm = True
    timeout = 10
    server: _Server

    def log_message(self, format: str, *args: Any) -> None:
        pass

    def do_GET(self) -> None:
        self._write(json.dumps({"data": [{"id": "m"}]}).encode())

    def do_POST(self) -> None:
        state = self.server.state
        self.rfile.read(int(self.headers.get("content-length", "0")))
        with state.lock:
            state.requests += 1
        content = state.content(self.headers.get("authorization", ""))
        choice = {"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}
        self._write(json.dumps({"model": "m", "choices": [choice]}).encode(), drip=state.mode == "drip")

    def _write(self, payload: bytes, *, drip: bool = False) -> None:
        budget = self.server.state.budget
        try:
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            if not drip:
                self.wfile.write(payload)
                return
            end = time.monotonic() + budget.drip_max_s
            for i in range(len(payload)):
                if time.monotonic() >= end:
                    self.close_connection = True
                    return
                self.wfile.write(payload[i : i + 1])
                self.wfile.flush()
                time.sleep(budget.drip_s)
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    block_on_close = False

    def __init__(self, state: _State) -> None:
        super().__init__(("127.0.0.1", 0), _Handler)
        self.state = state

    def handle_error(self, request: Any, client_address: Any) -> None:
        pass


@contextlib.contextmanager
def _serve(state: _State) -> Iterator[str]:
    server = _Server(state)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/v1"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


# -- the checks ------------------------------------------------------------------------------------


def key_forms(key: str) -> list[str]:
    """The forms of ``key`` that must appear nowhere (independent of the library's own redaction)."""
    raw = key.encode("utf-8")
    forms = {
        key,
        repr(key)[1:-1],
        json.dumps(key)[1:-1],
        urllib.parse.quote(key, safe=""),
        urllib.parse.quote_plus(key),
        base64.b64encode(raw).decode(),
        base64.b64encode(b":" + raw).decode(),
    }
    forms.update(piece for piece in key.split("\n") if len(piece) >= 4)
    return sorted(forms, key=len, reverse=True)


def _leaks(text: str, key: str) -> list[str]:
    return [form for form in key_forms(key) if form in text]


class _Capture(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def _jsonable(value: Any) -> str:
    return json.dumps(value, default=repr, ensure_ascii=False)


def _run_target(mode: str, target: str, url: str, budget: Budget, out: Path) -> tuple[str, Any]:
    """Run one target; ``(outcome, result)``; a clear error per item is part of the outcome."""
    # the short deadline is what the drip mode probes; the other modes get room to read a 5 MB answer
    timeout = budget.timeout_s if mode == "drip" else max(budget.timeout_s, 30.0)
    retry = RetryPolicy(max_attempts=budget.attempts, base_delay_s=0.05, max_delay_s=0.1, max_elapsed_s=60.0)
    backend = OpenAICompatibleBackend(
        url, "m", api_key_env=KEY_ENV, timeout=timeout, retry=retry, max_answer_chars=budget.max_answer_chars
    )
    with backend:
        annotations = synthetic_annotations(budget.n, seed=0)
        if target == "describe":
            config = DescribeConfig(
                max_attempts=budget.attempts, concurrency=2, max_answer_chars=budget.max_answer_chars
            )
            result = describe(
                annotations, backend, log_path=out / "descriptions.jsonl", config=config, seed=0, progress=False
            )
            outcome = f"complete: {len(result.descriptions)} described, {len(result.failures)} failed"
            flags = sorted({f for d in result.descriptions for f in d.flags})
            return outcome + (f" (flagged {', '.join(flags)})" if flags else ""), [
                *(d.to_json() for d in result.descriptions),
                *(f.to_json() for f in result.failures),
            ]
        results: list[Any] = []
        errors: list[str] = []
        if target == "judge":
            judge = LLMJudge(backend)
            for annotation in annotations:
                try:
                    results.append(judge.judge("go to the sofa", annotation))
                except LangQDError as error:
                    errors.append(_one_line_error(error))
        else:
            planner = LLMPlanner(backend, cache=out / "plans.jsonl", retries=1)
            for i in range(budget.n):
                try:
                    results.append(planner.plan(f"walk past the statue to the sofa ({i})", paper_layout()))
                except LangQDError as error:
                    errors.append(_one_line_error(error))
        kinds = sorted({e.split(":")[0] for e in errors})
        outcome = f"{len(results)} answered, {len(errors)} clear errors" + (f" ({', '.join(kinds)})" if kinds else "")
        return outcome, [repr(r) for r in results] + errors


def _one_line_error(error: BaseException) -> str:
    text = f"{type(error).__name__}: {error}"
    if "\n" in text or "\r" in text:
        raise AssertionError(f"a multi-line error message: {text[:200]!r}")
    return text


def run_cell(mode: str, target: str, budget: Budget | None = None) -> Cell:
    """Run one mode against one target and judge whether it held (see the module)."""
    budget = budget or Budget()
    key = NEWLINE_KEY if mode == "newline_key" else GOOD_KEY
    state = _State(mode, target, budget)
    problems: list[str] = []
    stderr, stdout, capture = io.StringIO(), io.StringIO(), _Capture()
    root = logging.getLogger()
    old_level, old_env = root.level, os.environ.get(KEY_ENV)
    os.environ[KEY_ENV] = key
    root.addHandler(capture)
    root.setLevel(logging.DEBUG)
    started = time.monotonic()
    outcome, result = "", None
    with tempfile.TemporaryDirectory(prefix="langqd-hostile-") as tmp, _serve(state) as url:
        out = Path(tmp)
        try:
            with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
                outcome, result = _run_target(mode, target, url, budget, out)
        except LangQDError as error:
            try:
                line = _one_line_error(error)
                outcome = "clear error: " + line.split(":")[0]
                result = line
            except AssertionError as multi:
                problems.append(str(multi))
        except Exception as error:
            problems.append(f"uncaught {type(error).__name__}: {str(error)[:200]}")
            outcome = f"traceback: {type(error).__name__}"
        finally:
            root.removeHandler(capture)
            root.setLevel(old_level)
            if old_env is None:
                os.environ.pop(KEY_ENV, None)
            else:
                os.environ[KEY_ENV] = old_env
        seconds = time.monotonic() - started
        texts = {"stderr": stderr.getvalue(), "stdout": stdout.getvalue(), "logs": "\n".join(capture.lines)}
        texts["result"] = _jsonable(result)
        limit = budget.n * (4 * budget.max_answer_chars + 16_384) + 65_536
        for path in sorted(p for p in out.rglob("*") if p.is_file()):
            data = path.read_bytes()
            try:
                texts[path.name] = data.decode("utf-8")
            except UnicodeDecodeError:
                problems.append(f"{path.name} is not valid UTF-8")
                texts[path.name] = data.decode("utf-8", "replace")
            if len(data) > limit:
                problems.append(f"{path.name} holds {len(data)} bytes (an answer stored whole?)")
        if target == "describe" and mode != "newline_key" and not problems:
            log = out / "descriptions.jsonl"
            settled = {r["trajectory_index"] for r in read_jsonl(log) if r.get("type") in ("description", "failure")}
            if len(settled) != budget.n:
                problems.append(f"{budget.n - len(settled)} trajectories lost (neither described nor failed)")
    for where, text in texts.items():
        leaked = _leaks(text, key)
        if leaked:
            problems.append(f"the key ({len(leaked)} forms) is in {where}")
    if mode == "newline_key" and state.requests:
        problems.append(f"{state.requests} requests sent with a key that cannot be a header")
    if seconds > budget.max_seconds:
        problems.append(f"took {seconds:.1f} s > {budget.max_seconds:g} s")
    most = budget.n * budget.attempts * 2  # a judge re-ask or a planner retry per item at most
    if state.requests > most:
        problems.append(f"{state.requests} requests > {most}")
    return Cell(mode, target, not problems, outcome, seconds, state.requests, problems)


def run(
    modes: Sequence[str] = MODES,
    targets: Sequence[str] = TARGETS,
    budget: Budget | None = None,
    *,
    on_cell: Callable[[Cell], None] | None = None,
) -> list[Cell]:
    """Every mode x target cell, in order."""
    cells = []
    for mode in modes:
        for target in targets:
            cell = run_cell(mode, target, budget)
            cells.append(cell)
            if on_cell is not None:
                on_cell(cell)
    return cells


def table(cells: Sequence[Cell]) -> str:
    """The cells as a Markdown table (mode x target: held/failed, what happened, requests, seconds)."""
    lines = ["| mode | target | verdict | what happened | requests | s |", "|---|---|---|---|---:|---:|"]
    for c in cells:
        verdict = "held" if c.held else "**failed**: " + "; ".join(c.problems)
        lines.append(f"| {c.mode} | {c.target} | {verdict} | {c.outcome} | {c.requests} | {c.seconds:.1f} |")
    held = sum(c.held for c in cells)
    lines.append("")
    lines.append(f"{held} of {len(cells)} held.")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line: run the cells, print the table, exit 1 when a cell failed."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--targets", nargs="+", choices=TARGETS, default=list(TARGETS))
    parser.add_argument("--n", type=int, default=Budget.n, help="items per cell")
    parser.add_argument("--timeout-s", type=float, default=Budget.timeout_s, help="the backend's request deadline")
    parser.add_argument("--drip-s", type=float, default=Budget.drip_s)
    parser.add_argument("--drip-max-s", type=float, default=Budget.drip_max_s)
    parser.add_argument("--huge-chars", type=int, default=Budget.huge_chars)
    parser.add_argument("--max-answer-chars", type=int, default=Budget.max_answer_chars)
    args = parser.parse_args(argv)
    budget = Budget(
        n=args.n,
        timeout_s=args.timeout_s,
        drip_s=args.drip_s,
        drip_max_s=args.drip_max_s,
        huge_chars=args.huge_chars,
        max_answer_chars=args.max_answer_chars,
    )
    cells = run(
        args.modes,
        args.targets,
        budget,
        on_cell=lambda c: print(
            f"  {c.mode} x {c.target}: {'held' if c.held else 'FAILED'} ({c.seconds:.1f} s)", file=sys.stderr
        ),
    )
    print(table(cells))
    return 0 if all(c.held for c in cells) else 1


if __name__ == "__main__":
    sys.exit(main())
