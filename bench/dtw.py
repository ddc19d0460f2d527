"""Speed of our subsequence DTW against dtaidistance's C subsequence alignment, same problems.

    .venv/bin/python bench/dtw.py [--json] [--repeats N] [--write-docs docs/benchmarks.md]

Problems: a multivariate reference of M = 2,000 and M = 20,000 samples (K = 4 channels, a
random walk per channel, like a magnetic map's B and G components at 0.1 m spacing) and a query
of N = 200 samples cut from it with noise, seeded. Contenders, measured interleaved (the machine
is shared and noisy), alternating which goes first, medians over the repetitions:

* **ours** — ``estimator.dtw.subsequence_dtw(query, reference)``: numba, two rows, start index
  carried, cost D(N, b*), a*, b* and the best cost outside b*'s neighbourhood (Eq. 19–21).
* **dtaidistance** — ``subsequence_alignment(query, reference, penalty=0, use_c=True)`` then
  ``align()`` and ``best_match()`` (its C ``warping_paths_fast`` fills the (N+1) × (M+1) matrix,
  then the best end and its path give the segment): what its users call to get (a*, b*).
  ``align()`` alone is reported too, for information.

Both use the squared Euclidean local cost and no step penalty, so they solve the same problem:
the run checks that the ends agree and that their costs agree ((value · N)² = D(N, b*)).
One warm-up call each first (numba's compilation or cache load is not timed).
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402
from dtaidistance.subsequence.dtw import subsequence_alignment  # noqa: E402

from bench import _report  # noqa: E402
from estimator.dtw import subsequence_dtw  # noqa: E402

SIZES = (2_000, 20_000)
N_QUERY = 200
CHANNELS = 4


def problem(m: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref = np.cumsum(rng.normal(size=(m, CHANNELS)), axis=0)
    start = int(rng.integers(0, m - N_QUERY))
    query = ref[start : start + N_QUERY] + rng.normal(scale=0.2, size=(N_QUERY, CHANNELS))
    return np.ascontiguousarray(query), np.ascontiguousarray(ref)


def ours(q: np.ndarray, r: np.ndarray) -> tuple[float, int, int]:
    m = subsequence_dtw(q, r)
    return m.cost, m.start, m.end


def theirs(q: np.ndarray, r: np.ndarray) -> tuple[float, int, int]:
    sa = subsequence_alignment(q, r, penalty=0.0, use_c=True)
    sa.align()
    best = sa.best_match()
    a, b = best.segment
    return (float(best.value) * q.shape[0]) ** 2, int(a), int(b)


def theirs_align_only(q: np.ndarray, r: np.ndarray) -> None:
    subsequence_alignment(q, r, penalty=0.0, use_c=True).align()


def _time(fn: Any, q: np.ndarray, r: np.ndarray) -> float:
    t0 = time.perf_counter()
    fn(q, r)
    return time.perf_counter() - t0


def run(repeats: int) -> dict[str, Any]:
    out: dict[str, Any] = {"n_query": N_QUERY, "channels": CHANNELS, "repeats": repeats,
                           "sizes": []}  # fmt: skip
    for m in SIZES:
        q, r = problem(m, seed=m)
        a, b = ours(q, r), theirs(q, r)  # warm-up and the agreement check
        agree = a[2] == b[2] and abs(a[0] - b[0]) <= 1e-6 * max(1.0, a[0])
        times: dict[str, list[float]] = {"ours": [], "dtaidistance": [], "dtaidistance_align": []}
        for i in range(repeats):
            order = [("ours", ours), ("dtaidistance", theirs),
                     ("dtaidistance_align", theirs_align_only)]  # fmt: skip
            if i % 2:
                order.reverse()
            for name, fn in order:
                times[name].append(_time(fn, q, r))
        med = {k: statistics.median(v) for k, v in times.items()}
        ratios = [t / o for o, t in zip(times["ours"], times["dtaidistance"], strict=True)]
        out["sizes"].append({
            "m_reference": m,
            "ours_ms": round(med["ours"] * 1e3, 3),
            "dtaidistance_ms": round(med["dtaidistance"] * 1e3, 3),
            "dtaidistance_align_only_ms": round(med["dtaidistance_align"] * 1e3, 3),
            "ratio": round(med["dtaidistance"] / med["ours"], 2),
            "ratio_range": [round(min(ratios), 2), round(max(ratios), 2)],
            "same_end_and_cost": bool(agree),
            "ours_match": [round(a[0], 6), a[1], a[2]],
            "dtaidistance_match": [round(b[0], 6), b[1], b[2]],
        })  # fmt: skip
    out["machine"] = _report.machine_text(_report.machine("numpy", "numba", "dtaidistance"))
    return out


def format_text(r: dict[str, Any]) -> str:
    lines = [
        f"query N = {r['n_query']}, {r['channels']} channels, median of {r['repeats']} "
        "interleaved repetitions; compilation excluded.",
        "",
        f"{'M reference':>12s} {'ours ms':>9s} {'dtaidistance ms':>16s} {'(align only)':>13s} "
        f"{'ratio':>6s} {'per rep':>11s} {'same match':>11s}",
    ]
    for s in r["sizes"]:
        lo, hi = s["ratio_range"]
        rng = f"{lo:.1f}–{hi:.1f}"
        lines.append(
            f"{s['m_reference']:12,d} {s['ours_ms']:9.2f} {s['dtaidistance_ms']:16.2f} "
            f"{s['dtaidistance_align_only_ms']:13.2f} {s['ratio']:6.2f} {rng:>11s} "
            f"{'yes' if s['same_end_and_cost'] else 'NO':>11s}"
        )
    lines += ["", "ratio = dtaidistance / ours (> 1: ours is faster)", f"machine: {r['machine']}"]
    return "\n".join(lines)


def write_docs(path: Path, r: dict[str, Any]) -> None:
    """Write (or replace) this benchmark's section of ``path``, leaving other sections be."""
    _report.write_bench_section(
        path,
        "bench/dtw.py",
        "## Subsequence DTW against dtaidistance's C subsequence alignment",
        format_text(r),
        "Ours is `estimator.dtw.subsequence_dtw` (numba, two rows of the accumulated cost, the "
        "start index carried beside them: O(N·M) time, O(M) memory). The anchor is "
        "`dtaidistance.subsequence.dtw.subsequence_alignment(q, ref, penalty=0, use_c=True)`, "
        "`align()` then `best_match()` (C warping paths over the full matrix). Same problems "
        "(random-walk channels, query cut from the reference with noise, seeded), same squared "
        "Euclidean cost; the run checks that both find the same end and cost.",
    )


def main(argv: list[str] | None = None) -> int:
    args = _report.arguments(__doc__, 15, "interleaved repetitions (15)").parse_args(argv)
    r = run(max(1, args.repeats))
    _report.report(r, args, format_text, write_docs)
    return 0 if all(s["same_end_and_cost"] for s in r["sizes"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
