"""docs/protocol.md's instruction kinds and vibration codes (issue 8, bar 4) are the code's: a
device programmer implements a client from that page alone, so its tables must not drift from
``app.guidance``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import get_args

from app.guidance import KIND_VIBRATION, VIBRATION_CODE_IDS, VIBRATION_MS
from app.guidance.messages import InstructionKind

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def _table_after(heading: str) -> list[list[str]]:
    """The rows (cells stripped of backticks) of the first Markdown table after ``heading``."""
    text = DOC.read_text(encoding="utf-8")
    start = text.index(heading)
    rows: list[list[str]] = []
    for line in text[start:].splitlines()[1:]:
        if line.startswith("|"):
            cells = [c.replace("`", "").strip() for c in line.strip().strip("|").split("|")]
            if not set("".join(cells)) <= set("-: "):
                rows.append(cells)
        elif rows:
            break
    return rows[1:]  # without the header row


def test_every_instruction_kind_is_documented_with_its_vibration() -> None:
    rows = _table_after("**Instruction kinds and their vibration codes**")
    doc = {kind: vib for kind, _meaning, vib in rows}
    code = {k: ("(its direction)" if v == "(direction)" else v) for k, v in KIND_VIBRATION.items()}
    assert doc == code
    assert set(doc) == set(get_args(InstructionKind))


def test_every_vibration_code_is_documented_with_its_id_and_pattern() -> None:
    rows = _table_after("**Vibration codes**")
    doc = {
        code: (int(i), tuple(int(x) for x in re.findall(r"\d+", pattern)))
        for i, code, pattern in rows
    }
    assert doc == {name: (VIBRATION_CODE_IDS[name], ms) for name, ms in VIBRATION_MS.items()}
