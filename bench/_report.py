"""What the speed benchmarks (bench/dtw.py, bench/estimator.py) share: their options, the
machine a figure was measured on, and the section each writes into docs/benchmarks.md."""

from __future__ import annotations

import argparse
import json
import os
import platform
from collections.abc import Callable, Mapping
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from app.docs_sections import write_section


def arguments(doc: str | None, repeats: int, repeats_help: str) -> argparse.ArgumentParser:
    """The options of a benchmark: ``--json``, ``--repeats N``, ``--write-docs MD``."""
    p = argparse.ArgumentParser(description=doc.splitlines()[0] if doc else None)
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--repeats", type=int, default=repeats, help=repeats_help)
    p.add_argument("--write-docs", type=Path, metavar="MD", help="also write the section into MD")
    return p


def report(
    r: dict[str, Any],
    args: argparse.Namespace,
    format_text: Callable[[dict[str, Any]], str],
    write_docs: Callable[[Path, dict[str, Any]], None],
) -> None:
    """Print the figures ``r`` (JSON with ``--json``, else the text table) and, with
    ``--write-docs MD``, write the benchmark's section into MD."""
    print(json.dumps(r, indent=2) if args.json else format_text(r))
    if args.write_docs:
        write_docs(args.write_docs, r)


def cpu_name() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` knows (often only
    the architecture)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def package_version(dist: str) -> str:
    try:
        return version(dist)
    except PackageNotFoundError:
        return "?"


def machine(*packages: str) -> dict[str, str]:
    """The CPU, how many, Python's version and each of ``packages``' (the figures depend on
    them all)."""
    m = {"cpu": cpu_name(), "cpus": str(os.cpu_count()), "python": platform.python_version()}
    return m | {p: package_version(p) for p in packages}


def machine_text(m: Mapping[str, str]) -> str:
    """``cpu, N CPUs; Python x.y.z, numpy a.b.c, ...``: :func:`machine` as the tables print it."""
    packages = [f"{k} {v}" for k, v in m.items() if k not in {"cpu", "cpus", "python"}]
    return ", ".join([f"{m['cpu']}, {m['cpus']} CPUs; Python {m['python']}", *packages])


def write_bench_section(path: Path, script: str, heading: str, table: str, about: str) -> None:
    """Write (or replace) ``script``'s section of ``path``: its heading, the command that wrote
    it, its text table, and ``about`` (what was measured against what), leaving other sections
    be."""
    write_section(
        path,
        script,
        [
            heading,
            "",
            f"Written by `.venv/bin/python {script} --write-docs docs/benchmarks.md`.",
            "",
            "```",
            table,
            "```",
            "",
            about,
        ],
        title="# Benchmarks",
    )
