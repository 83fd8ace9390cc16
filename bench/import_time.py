"""Import time of every langqd subpackage, each in fresh interpreters, with ``import torch`` as the baseline.

Run by hand (not in CI):

    python bench/import_time.py               # median of 7 fresh processes per row
    python bench/import_time.py --runs 11 --json

Each run starts a new interpreter and times the ``import`` statement alone (``time.perf_counter``
around it, so the interpreter's own start-up is left out). For a subpackage that loads torch,
a second series of fresh interpreters imports torch first and then times the subpackage: that is
its cost *beyond* ``import torch`` (the budget of issue 15: at most 2 s for ``langqd.model``).
The table also says which heavy libraries each import leaves in ``sys.modules``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

MODULES = (
    "langqd",
    "langqd.envs",
    "langqd.qd",
    "langqd.annotate",
    "langqd.llm",
    "langqd.model",
    "langqd.evaluate",
    "langqd.pipeline",
    "langqd.cli",
)
"""The rows after the baseline: the package, its subpackages in stage order, and the command line."""

HEAVY = ("torch", "sklearn", "scipy.stats", "scipy.spatial", "scipy.ndimage", "matplotlib", "httpx")
"""Libraries whose presence in ``sys.modules`` after the import the table reports."""

_PROBE = """
import json, sys, time
pre = {pre!r}
if pre:
    __import__(pre)
t = time.perf_counter()
__import__({module!r})
dt = time.perf_counter() - t
print(json.dumps({{"s": dt, "loaded": [m for m in {heavy!r} if m in sys.modules]}}))
"""


def _once(module: str, pre: str = "") -> tuple[float, list[str]]:
    """Seconds a fresh interpreter spends on ``import module`` (after ``import pre``); the heavy libraries loaded."""
    code = _PROBE.format(pre=pre, module=module, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    row = json.loads(out.strip().splitlines()[-1])
    return float(row["s"]), list(row["loaded"])


def measure(module: str, runs: int, pre: str = "") -> tuple[float, list[str]]:
    """Median seconds of ``runs`` fresh-process imports of ``module``, and the heavy libraries it loaded."""
    times: list[float] = []
    loaded: list[str] = []
    for _ in range(runs):
        seconds, loaded = _once(module, pre)
        times.append(seconds)
    return statistics.median(times), loaded


def _fmt(seconds: float) -> str:
    """Seconds as ``"12 ms"`` below 0.1 s, else ``"1.23 s"``."""
    return f"{seconds * 1000:.0f} ms" if seconds < 0.1 else f"{seconds:.2f} s"


def main() -> None:
    """Measure the baseline and every row, print a Markdown table (or JSON with ``--json``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="fresh interpreters per measurement (median)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a Markdown table")
    args = parser.parse_args()

    torch_s, _ = measure("torch", args.runs)
    rows = []
    for module in MODULES:
        seconds, loaded = measure(module, args.runs)
        beyond = measure(module, args.runs, pre="torch")[0] if "torch" in loaded else None
        rows.append({"module": module, "s": seconds, "beyond_torch_s": beyond, "loaded": loaded})
    if args.json:
        print(json.dumps({"runs": args.runs, "torch_s": torch_s, "rows": rows}, indent=2))
        return
    print(f"median of {args.runs} fresh interpreters per row; Python {sys.version.split()[0]}\n")
    print("| import | time | beyond `import torch` | heavy libraries loaded |")
    print("| --- | ---: | ---: | --- |")
    print(f"| `torch` (baseline) | {_fmt(torch_s)} | | torch |")
    for row in rows:
        beyond = _fmt(row["beyond_torch_s"]) if row["beyond_torch_s"] is not None else "(no torch)"
        loaded = ", ".join(row["loaded"]) or "none of them"
        print(f"| `{row['module']}` | {_fmt(row['s'])} | {beyond} | {loaded} |")


if __name__ == "__main__":
    main()
