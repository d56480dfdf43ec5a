"""Run the benchmarks: ``python -m benchmarks`` (all) or ``python -m benchmarks trial``;
``python -m benchmarks compare A.json B.json`` sets two result files side by side."""

from __future__ import annotations

import dataclasses
import importlib
import os
import pkgutil
import sys
from pathlib import Path

import benchmarks


def compare(paths: list[str]) -> None:
    from benchmarks.compare import ResultFileError, side_by_side

    if len(paths) != 2:
        raise SystemExit("error: compare takes two result files: compare A.json B.json")
    try:
        print("\n".join(side_by_side(Path(paths[0]), Path(paths[1]))))
    except ResultFileError as exc:
        raise SystemExit(f"error: {exc}") from None


def main(names: list[str]) -> None:
    if names[:1] == ["compare"]:
        compare(names[1:])
        return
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
        ran_at = benchmarks.commit()  # before the run: the checkout may move on meanwhile
        results = module.run()
        for result in results:
            note = f"  ({result.note})" if result.note else ""
            print(f"{result.name:<48} {result.value:>12.4g} {result.unit}{note}")
        # One result file a run: the benchmark's own record where it writes one (soak, ble).
        if not getattr(module, "WRITES_ITS_OWN_RESULT", False):
            figures = [dataclasses.asdict(result) for result in results]
            benchmarks.write_result(name, {"figures": figures}, ran_at=ran_at)
        print(f"({benchmarks.load_average()} after {name})")


if __name__ == "__main__":
    # Commands timed in fresh processes run as an installed package does, with bytecode
    # caches: without them every process compiles daq and its libraries from source.
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    main(sys.argv[1:])
