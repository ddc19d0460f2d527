"""``lodestone evaluate``: accuracy on the shared real recordings or on any CSV v1 recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from app.docs_sections import write_section
from app.evaluation import (
    ALIGNMENT_NOTE,
    RunResult,
    ablation_variants,
    evaluate_recording,
    format_table,
)
from estimator import EstimatorSettings
from maps.formats.datasets import FOOT_IMU_RECORDINGS, recordings_dir
from maps.formats.recording import Recording, read_recording, read_truth


def register(sub: Any) -> None:
    p = sub.add_parser(
        "evaluate",
        help="run the estimator on recordings and print accuracy tables",
        description="With no recording, runs the shared real recordings (../shared/data, or "
        "$LODESTONE_RECORDINGS_DIR). " + ALIGNMENT_NOTE,
    )
    p.add_argument("recordings", nargs="*", type=Path, help="CSV v1 recordings")
    p.add_argument("--truth", type=Path, help="ground truth for a single recording (t x y [z])")
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--no-ablation", action="store_true", help="skip the ablation table")
    p.add_argument("--write-docs", type=Path, metavar="MD", help="also write the tables to MD")
    p.add_argument(
        "--walker", action="append", default=[], metavar="FIELD=VALUE",
        help="sim suite: override a field of every trial's walker profile "
        "(estimator/sim/gait.py WalkerProfile), e.g. --walker rolling_foot=true",
    )  # fmt: skip
    p.add_argument(
        "--suite", choices=("imu", "kok", "sim", "guidance", "mts-attitude"), default="imu",
        help="imu (default): the foot-IMU recordings; kok: magnetic map matching on Kok et al.'s "
        "walks, against the plain subsequence-DTW anchor; sim: full fusion (IMU + MTS + map) on "
        "the simulated demo building's routes R1-R3, four trials each; mts-attitude: the MTS's "
        "orientation: the foot (thesis), the walking direction (default) or an IMU on the MTS, "
        "on the sim suite's walks; guidance: turn-by-turn "
        "guidance on those fused poses (and a wrong turn, a turn back), measured against the "
        "true position",
    )  # fmt: skip
    p.set_defaults(func=run)


def _shared() -> list[Recording]:
    found = []
    for r in FOOT_IMU_RECORDINGS:
        if r.available():
            found.append(r.load())
        else:
            print(
                f"SKIPPED {r.name}: not found at {r.path()}; it comes from {r.repository}",
                file=sys.stderr,
            )
    return found


def run(args: argparse.Namespace) -> int:
    if args.suite == "kok":
        from app.kok_suite import run_kok_command

        return run_kok_command(args)
    if args.suite == "sim":
        from app.sim_suite import run_sim_command

        return run_sim_command(args)
    if args.suite == "mts-attitude":
        from app.mts_attitude_suite import run_mts_attitude_command

        return run_mts_attitude_command(args)
    if args.suite == "guidance":
        from app.guidance_suite import run_guidance_command

        return run_guidance_command(args)
    if args.recordings:
        recs = [read_recording(p) for p in args.recordings]
        if args.truth is not None:
            if len(recs) != 1:
                raise ValueError("--truth goes with exactly one recording")
            recs[0] = Recording(recs[0].name, recs[0].samples, read_truth(args.truth),
                                recs[0].meta, recs[0].source)  # fmt: skip
    else:
        recs = _shared()
        if not recs:
            print(f"no recordings found under {recordings_dir()}", file=sys.stderr)
            return 1
    settings = EstimatorSettings()
    results = [evaluate_recording(r, settings) for r in recs]
    ablation: list[tuple[str, list[RunResult]]] = []
    if not args.no_ablation:
        for label, variant in ablation_variants(settings):
            ablation.append((label, [evaluate_recording(r, variant) for r in recs]))
    if args.json:
        out: dict[str, Any] = {"runs": [r.as_json() for r in results]}
        if ablation:
            out["ablation"] = [
                {"variant": label, "runs": [r.as_json() for r in rs]} for label, rs in ablation
            ]
        out["note"] = ALIGNMENT_NOTE
        print(json.dumps(out, indent=2))
    else:
        print(format_table(results))
        print()
        print(ALIGNMENT_NOTE)
        if ablation:
            print()
            print(format_ablation(ablation))
    if args.write_docs:
        write_docs(args.write_docs, results, ablation)
    return 0


def format_ablation(ablation: list[tuple[str, list[RunResult]]]) -> str:
    names = [r.name for r in ablation[0][1]]
    head = f"{'variant':38s} " + " ".join(f"{_short(n):>9s}" for n in names)
    lines = [
        "Ablation (thesis Tables 3–4): final error in % of distance (SensorConnect), "
        "loop closure in m (x-io)",
        head,
    ]
    for label, rs in ablation:
        lines.append(f"{label:38s} " + " ".join(f"{_cell(r):>9s}" for r in rs))
    return "\n".join(lines)


def _short(name: str) -> str:
    return name.replace("SensorConnectData_", "SC")


def _cell(r: RunResult) -> str:
    if r.final_error_percent is not None:
        return f"{r.final_error_percent:.2f}%"
    if r.loop_closure_m is not None:
        return f"{r.loop_closure_m:.3f}m"
    return "—"


def write_docs(
    path: Path, results: list[RunResult], ablation: list[tuple[str, list[RunResult]]]
) -> None:
    """Write this suite's section of ``path`` (other suites' sections are kept)."""
    body = [
        "## Foot IMU on the shared real recordings",
        "",
        "Written by `lodestone evaluate --write-docs docs/accuracy.md` (do not edit by hand).",
        "All figures come from one set of default settings, the same for every recording.",
        "",
        "```",
        format_table(results),
        "```",
        "",
        ALIGNMENT_NOTE,
        "",
    ]
    if ablation:
        body += ["### Ablation", "", "```", format_ablation(ablation), "```", ""]
    write_section(path, "lodestone evaluate --suite imu", body)
