"""Run the benchmarks: ``python -m benchmarks`` (all) or ``python -m benchmarks trial``."""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys

import benchmarks


def main(names: list[str]) -> None:
    available = sorted(
        m.name.removeprefix("bench_")
        for m in pkgutil.iter_modules(benchmarks.__path__)
        if m.name.startswith("bench_")
    )
    unknown = sorted(set(names) - set(available))
    if unknown:
        raise SystemExit(f"unknown benchmark {unknown[0]!r}; choose from: {', '.join(available)}")
    print(benchmarks.header())
    for name in names or available:
        module = importlib.import_module(f"benchmarks.bench_{name}")
        print(f"\n## {name}")
        for result in module.run():
            note = f"  ({result.note})" if result.note else ""
            print(f"{result.name:<48} {result.value:>12.4g} {result.unit}{note}")
        print(f"({benchmarks.load_average()} after {name})")


if __name__ == "__main__":
    # Commands timed in fresh processes run as an installed package does, with bytecode
    # caches: without them every process compiles daq and its libraries from source.
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    main(sys.argv[1:])
