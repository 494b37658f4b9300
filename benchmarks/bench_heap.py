"""The retained heap of the hot loops (``stochsynth._allocator``) beside glibc's own trimming.

Usage::

    python benchmarks/bench_heap.py [--cases package_delivery_syscore car_park ...] [--repeat 3]
                                    [--out benchmarks/results/heap.md]

Per shipped case, ``stochsynth run NAME --quiet --json FILE`` in a fresh process, interleaved
``--repeat`` times with the same command in a process whose ``retained_heap`` does nothing (its
C library looked up as absent): wall time (imports included), the child's user and system CPU
seconds and peak RSS (``os.wait4``); medians.  glibc only (elsewhere both runs are the same).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _stamp import stamp

ROOT = Path(__file__).resolve().parents[1]
CASES = ["package_delivery_syscore", "car_park", "package_delivery", "package_delivery_heterogeneous", "bas4d"]
_RUN = "import sys; from stochsynth.cli.main import main; sys.exit(main(sys.argv[1:]))"
_OFF = "import stochsynth._allocator as a; a._libc = None; " + _RUN


def _child(code: str, args: list[str]) -> dict:
    start = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, cwd=ROOT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(args)} failed:\n{err[-2000:]}")
    return {"wall": wall, "user": usage.ru_utime, "sys": usage.ru_stime, "peak_mb": usage.ru_maxrss / 1024}


def measure(name: str, repeat: int) -> dict:
    runs: dict[str, list[dict]] = {"retained": [], "glibc": []}
    with tempfile.TemporaryDirectory() as tmp:
        args = ["run", name, "--quiet", "--json", str(Path(tmp) / "r.json")]
        for _ in range(repeat):
            runs["retained"].append(_child(_RUN, args))
            runs["glibc"].append(_child(_OFF, args))
    return {kind: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for kind, rs in runs.items()}


def _row(name: str, m: dict) -> str:
    on, off = m["retained"], m["glibc"]
    return (f"| `{name}` | {off['wall']:.2f} | {on['wall']:.2f} | {on['wall'] / off['wall']:.2f} | "
            f"{off['sys']:.2f} / {on['sys']:.2f} | {off['user']:.2f} / {on['user']:.2f} | "
            f"{off['peak_mb']:.0f} / {on['peak_mb']:.0f} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=CASES)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    results = {name: measure(name, args.repeat) for name in args.cases}
    lines = ["# The retained heap of the hot loops beside glibc's trimming", "", stamp("bench_heap.py"), "",
             f"`stochsynth run NAME --quiet --json FILE`, fresh processes, {args.repeat} interleaved runs each, "
             "medians; load average at the end "
             f"{os.getloadavg()[0]:.2f}.  glibc trimming: the same command with `retained_heap` doing nothing.", "",
             "| case | glibc trimming: wall (s) | retained: wall (s) | ratio | system CPU (s), trimming / retained "
             "| user CPU (s) | peak RSS (MB) |", "|---|---|---|---|---|---|---|",
             *(_row(name, m) for name, m in results.items())]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        Path(args.out).with_suffix(".json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
