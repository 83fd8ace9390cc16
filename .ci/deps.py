"""Write the two constraints files of the repository from what is declared and what was tested.

``python .ci/deps.py lock``
    ``constraints.txt``: the exact versions installed in the active virtual environment (the
    one the test suite just passed in), ``pip freeze`` without the editable langqd itself. The
    README's commands and ``.ci/run`` install with ``-c constraints.txt``, so a fresh machine
    gets what was tested.

``python .ci/deps.py minima``
    ``constraints-min.txt``: every requirement of ``pyproject.toml`` at its lower bound
    (``numpy>=1.24,<3`` -> ``numpy==1.24``), which ``.ci/run`` installs into a second
    environment to run a fast subset, so the lower bounds stay true. torch is the exception:
    only the local CPU build 2.13.0 can be installed on our machines, so it is pinned there.

``python .ci/deps.py check``
    Exit 1 if either file is out of date with ``pyproject.toml`` (a lock pin outside its range,
    or a minimum that moved); the test suite runs the same check.

Both files are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from langqd._core._deps import check_version, parse_requirement  # noqa: E402

LOCK = ROOT / "constraints.txt"
MINIMA = ROOT / "constraints-min.txt"
#: The only torch build our machines can install (a local CPU wheel); see the README.
TORCH_PIN = "2.13.0"

LOCK_HEADER = """\
# The exact versions the test suite last passed with (README's commands and .ci/run install with
# `-c constraints.txt`). Generated, not written by hand: after a passing `pytest` in the venv,
# run `python .ci/deps.py lock`. Users installing langqd into their own environment get the
# ranges of pyproject.toml instead.
"""

MINIMA_HEADER = """\
# Every requirement of pyproject.toml at its lower bound, for .ci/run's lowest-versions check.
# Generated: `python .ci/deps.py minima`. torch is pinned to the CPU build our machines install.
"""


def requirements() -> list[str]:
    """Every requirement line of ``pyproject.toml``: the runtime ones, then each extra's."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    lines = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        lines.extend(extra)
    return lines


def ranges() -> dict[str, list[tuple[str, tuple[int, ...]]]]:
    """The declared specifiers of each package, by canonical name (extras merged)."""
    out: dict[str, list[tuple[str, tuple[int, ...]]]] = {}
    for line in requirements():
        name, specifiers, _ = parse_requirement(line)
        out.setdefault(name, []).extend(specifiers)
    return out


def minima_text() -> str:
    """The text of ``constraints-min.txt``, from the lower bounds of ``pyproject.toml``."""
    pins: dict[str, str] = {}
    for name, specifiers in sorted(ranges().items()):
        lows = [bound for op, bound in specifiers if op in (">=", "==", "~=")]
        if name == "torch":
            pins[name] = TORCH_PIN
        elif lows:
            low = max(lows)
            pins[name] = ".".join(map(str, low + (0,) * max(0, 2 - len(low))))
    return MINIMA_HEADER + "".join(f"{name}=={version}\n" for name, version in pins.items())


def lock_text() -> str:
    """The text of ``constraints.txt``: ``pip freeze`` of the active environment, local labels dropped."""
    frozen = subprocess.run(
        [sys.executable, "-m", "pip", "freeze", "--exclude-editable"], check=True, capture_output=True, text=True
    ).stdout
    pins = []
    for line in frozen.splitlines():
        line = line.strip()
        if not line or line.startswith("#") or "==" not in line:
            continue
        name, _, version = line.partition("==")
        pins.append(f"{name.lower()}=={version.split('+')[0]}")
    return LOCK_HEADER + "".join(f"{pin}\n" for pin in sorted(pins))


def lock_problems(text: str) -> list[str]:
    """Pins of a lock text that fall outside the range ``pyproject.toml`` declares for them."""
    declared = ranges()
    problems = []
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        name = parse_requirement(line)[0]
        version = line.partition("==")[2]
        if name in declared and not check_version(version, declared[name]):
            problems.append(f"{line} is outside the declared range of {name}")
    missing = sorted(set(declared) - {parse_requirement(line)[0] for line in text.splitlines() if "==" in line})
    problems.extend(f"{name} is declared but not locked" for name in missing)
    return problems


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)
    os.replace(tmp, path)


def main(argv: list[str]) -> int:
    """Run one of ``lock``, ``minima``, ``check``."""
    command = argv[0] if argv else ""
    if command == "lock":
        text = lock_text()
        problems = lock_problems(text)
        if problems:
            print("not locking:\n  " + "\n  ".join(problems), file=sys.stderr)
            return 1
        write_atomic(LOCK, text)
        print(f"wrote {LOCK.name} ({text.count(chr(10)) - LOCK_HEADER.count(chr(10))} pins)")
        return 0
    if command == "minima":
        write_atomic(MINIMA, minima_text())
        print(f"wrote {MINIMA.name}")
        return 0
    if command == "check":
        problems = lock_problems(LOCK.read_text(encoding="utf-8"))
        if MINIMA.read_text(encoding="utf-8") != minima_text():
            problems.append(f"{MINIMA.name} is out of date: run python .ci/deps.py minima")
        for problem in problems:
            print(problem, file=sys.stderr)
        return 1 if problems else 0
    print("usage: python .ci/deps.py lock | minima | check", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
