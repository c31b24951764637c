"""Run every benchmark in this folder: ``make bench`` (or ``python benchmarks/run.py [NAME ...]``).

Each ``bench_*.py`` has a ``main() -> dict`` that measures something against a baseline taken
in the same run (the machine is shared and noisy, so only ratios within one run compare) and
returns its figures; this runner prints them as a table and, with ``--json``, as JSON.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    files = sorted(HERE.glob("bench_*.py"))
    known = [f.stem.removeprefix("bench_") for f in files]
    unknown = [n for n in args.names if n not in known]
    if unknown:
        # A misspelt name used to run nothing and exit 0, which looks like a quiet success.
        print(
            f"run.py: no benchmark {unknown[0]!r}; choose from {', '.join(known)}",
            file=sys.stderr,
        )
        return 2
    if args.names:
        files = [f for f in files if f.stem.removeprefix("bench_") in args.names]
    results = {}
    # A benchmark may hand its own functions to worker processes (bench_voice's denoised
    # conditions, spawned): they pickle by module name, so each module is importable by
    # name, here and in a spawned child (which is given this sys.path).
    sys.path.insert(0, str(HERE))
    for path in files:
        spec = importlib.util.spec_from_file_location(path.stem, path)
        assert spec and spec.loader
        module = importlib.util.module_from_spec(spec)
        sys.modules[path.stem] = module
        spec.loader.exec_module(module)
        t0 = time.perf_counter()
        figures = module.main()
        figures["bench_wall_s"] = round(time.perf_counter() - t0, 2)
        results[path.stem.removeprefix("bench_")] = figures
        if not args.json:
            print(
                f"== {path.stem.removeprefix('bench_')}: {module.__doc__.strip().splitlines()[0]}"
            )
            for key, value in figures.items():
                print(f"   {key:<36} {value}")
    if args.json:
        meta = {
            "date": time.strftime("%Y-%m-%d"),
            # docs/BENCHMARKS.md records when (to the minute) and on what CPU: the
            # architecture alone ("x86_64") does not tell one machine from another.
            "utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "machine": platform.machine(),
            "cpu": _cpu_model(),
            "python": platform.python_version(),
            "cpus": _cpus(),
        }
        print(json.dumps({"meta": meta, "results": results}, indent=2))
    return 0


def _cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name from Linux's ``cpuinfo``, else what :mod:`platform` knows."""
    try:
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


if __name__ == "__main__":
    sys.exit(main())
