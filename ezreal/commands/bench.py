"""`ezreal bench NAME`: benchmarks that print figures; with --json one object of named figures."""

from __future__ import annotations

import argparse
import importlib
import pkgutil


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures",
                            description="Benchmarks. Every one accepts --json and then prints one JSON object.")
    bench_sub = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    from ezreal import bench

    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda i: i.name):
        importlib.import_module(f"ezreal.bench.{info.name}").register(bench_sub)
