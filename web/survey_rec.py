"""The surveyor's *Survey* tab: record a survey from the dashboard.

The surveyor's device streams through the ingest websocket like any device, in a session of
kind ``survey`` on this floor (docs/protocol.md, ``session.start.kind``). Here the surveyor

1. **starts**: the newest running survey session on the floor is taken;
2. **marks** each node as they pass it (the *Mark* tool, a click near the node, or the
   *Node passed* list and *Mark passed*). A mark's device time is the newest stored batch's
   last sample time plus the time since that batch arrived (at most ``MAX_EXTRAPOLATE_S``):
   the device's clock as of the click. The poses on the live bus are no use for this: a final
   pose is emitted only when the next stance closes, up to a stride late;
3. **stops**: the session's stored raw batches and the marks go to
   :func:`maps.survey.build_edge_maps`; every edge walked between two consecutive marks gets a
   new map version (``source="survey"``, the session as its source, the marks in its details),
   and the built map is shown in the *Map* tab.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from estimator.types import Samples
from maps import repository as repo
from maps.arrays import unpack_arrays
from maps.errors import InvalidError
from maps.survey import Mark, build_edge_maps, survey_edges_from_db

if TYPE_CHECKING:
    from web.surveyor import SurveyorView

MAX_EXTRAPOLATE_S = 1.0
MARK_RGB = (0, 160, 70)
NONE = "(choose a node)"


def session_samples(db: Any, session_id: int) -> Samples:
    """Every stored raw batch of a session, in sequence order, as one block."""
    parts, after = [], -1
    while True:
        chunks = repo.list_raw_chunks(db, session_id, after_seq=after)
        if not chunks:
            break
        parts += [samples_of(unpack_arrays(c.data)) for c in chunks]
        after = chunks[-1].seq
    return Samples.concatenate(parts)


def samples_of(a: Any) -> Samples:
    """One stored raw batch's arrays as ``Samples``."""
    return Samples(
        np.asarray(a["t_s"], np.float64), np.asarray(a["accel_mps2"], np.float64),
        np.asarray(a["gyro_radps"], np.float64),
        np.asarray(a["mag_ut"], np.float64) if "mag_ut" in a else None,
        np.asarray(a["mts_ut"], np.float64) if "mts_ut" in a else None)  # fmt: skip


def device_time_now(db: Any, session_id: int, now: dt.datetime | None = None) -> float | None:
    """The device's clock now, as far as the server knows it (see the module docstring)."""
    c = repo.latest_raw_chunk(db, session_id)
    if c is None:
        return None
    got = c.received_at if c.received_at.tzinfo else c.received_at.replace(tzinfo=dt.UTC)
    age_s = ((now or dt.datetime.now(dt.UTC)) - got).total_seconds()
    return float(c.t_end_s) + min(max(age_s, 0.0), MAX_EXTRAPOLATE_S)


class SurveyPanel:
    """The *Survey* tab of one surveyor's client."""

    def __init__(self, view: SurveyorView) -> None:
        self.v = view
        self.session_id: int | None = None
        self.marks: list[Mark] = []
        self.handles: list[Any] = []
        self.last_status = ""
        gui = view.client.gui
        gui.add_markdown("Start a survey session (kind *survey*) on the device on this floor, "
                         "press *Start survey*, mark every node as you pass it (tool *Mark*, "
                         "or the list below), then *Stop and build map*.")  # fmt: skip
        self.gui_start = gui.add_button("Start survey")
        self.gui_state = gui.add_markdown("_no survey running_")
        self.gui_node = gui.add_dropdown("Node passed", (NONE,), initial_value=NONE)
        self.gui_mark = gui.add_button("Mark passed", disabled=True)
        self.gui_undo = gui.add_button("Undo last mark", disabled=True)
        self.gui_marks = gui.add_markdown("")
        self.gui_stop = gui.add_button("Stop and build map", disabled=True, color="green")
        self.gui_result = gui.add_markdown("")
        self.refresh_nodes()
        self.gui_start.on_click(lambda _: self._start())
        self.gui_mark.on_click(lambda _: self._mark_chosen())
        self.gui_undo.on_click(lambda _: self._undo())
        self.gui_stop.on_click(lambda _: self._stop())

    def _node_choices(self) -> dict[str, int]:
        g = self.v.floor
        return {f"#{n['id']} {n['name'] or n['kind']}"[:60]: n["id"]
                for n in (g.nodes if g else [])}  # fmt: skip

    def refresh_nodes(self) -> None:
        choices = self._node_choices()
        keep = self.gui_node.value if self.gui_node.value in choices else NONE
        self.gui_node.options = (NONE, *choices)
        _put_text(self.gui_node, keep)

    # -- start -----------------------------------------------------------------------------
    def _start(self) -> None:
        g = self.v.floor
        if g is None:
            self.v.status("**Refused:** No floor.")
            return
        with self.v.d.session_factory() as db:
            running = [s for s in repo.list_sessions(db, kinds=["survey"], status="active")
                       if s.floor_id == g.floor_id]  # fmt: skip
            sid = running[0].id if running else None
            device = running[0].device_id if running else None
        if sid is None:
            self.v.status("**Refused:** No survey session is running on this floor: start one "
                          "on the device (session kind *survey*), then press Start survey.")
            return
        self.session_id, self.marks = sid, []
        self._draw_marks()
        for h in (self.gui_mark, self.gui_undo, self.gui_stop):
            h.disabled = False
        self.gui_result.content = ""
        self.v.status(f"**Survey started:** session #{sid} (device #{device}). Mark every node "
                      f"as you pass it.")  # fmt: skip

    # -- marks -----------------------------------------------------------------------------
    def on_mark_click(self, x: float, y: float, radius_m: float) -> None:
        g = self.v.floor
        near = min(g.nodes if g else [], default=None,
                   key=lambda n: math.hypot(n["x_m"] - x, n["y_m"] - y))  # fmt: skip
        if near is None or math.hypot(near["x_m"] - x, near["y_m"] - y) > radius_m:
            self.v.status(f"Nothing within {radius_m:g} m of x {x:.2f}, y {y:.2f} to mark.")
            return
        self.mark(near["id"])

    def _mark_chosen(self) -> None:
        node_id = self._node_choices().get(self.gui_node.value)
        if node_id is None:
            self.v.status("**Refused:** Choose the node you passed first.")
            return
        self.mark(node_id)

    def mark(self, node_id: int) -> None:
        sid = self.session_id
        if sid is None:
            self.v.status("**Refused:** Start the survey first.")
            return
        with self.v.d.session_factory() as db:
            t = device_time_now(db, sid)
        if t is None:
            self.v.status("**Refused:** No data from the device yet: nothing to mark against.")
            return
        if self.marks and t <= self.marks[-1].t_s:
            self.v.status("**Refused:** The device's clock has not moved since the last mark.")
            return
        n = self.v.node(node_id)
        name = (n or {}).get("name") or ""
        self.marks.append(Mark(str(node_id), name, t))
        self._draw_marks()
        self.v.status(f"Marked node #{node_id} {name} at device time {t:.2f} s "
                      f"(mark {len(self.marks)})")  # fmt: skip

    def _undo(self) -> None:
        if self.marks:
            m = self.marks.pop()
            self.v.status(f"Removed the mark of node #{m.node} at {m.t_s:.2f} s")
            self._draw_marks()

    def _draw_marks(self) -> None:
        lines = [f"{i + 1}. #{m.node} {m.name} — t {m.t_s:.2f} s"
                 for i, m in enumerate(self.marks)]  # fmt: skip
        self.gui_marks.content = ("**Marks**\n\n" + "\n".join(lines)) if lines else ""
        scene = self.v.client.scene
        with self.v.client.atomic():
            for h in self.handles:
                h.remove()
            self.handles = []
            for m in self.marks:
                n = self.v.node(int(m.node))
                if n is not None:
                    self.handles.append(scene.add_icosphere(
                        f"/survey/m{m.node}", radius=0.45, color=MARK_RGB,
                        position=(n["x_m"], n["y_m"], 0.05), cast_shadow=False))  # fmt: skip

    # -- stop and build --------------------------------------------------------------------
    def _stop(self) -> None:
        sid, marks, g = self.session_id, list(self.marks), self.v.floor
        if sid is None or g is None:
            self.v.status("**Refused:** Start the survey first.")
            return
        self.v.status(f"Building the map from session #{sid} and {len(marks)} marks …")
        with self.v.d.session_factory() as db:
            samples = session_samples(db, sid)
            edges = survey_edges_from_db(db, [e.id for e in repo.list_edges(db, g.building_id)])
        try:
            built = build_edge_maps(samples, marks, edges)
        except ValueError as e:
            self.v.status(f"**Refused:** Build map refused — **marks**: {e}. Nothing was stored.")
            return
        viewer = self.v.viewer
        mark_rows = [dataclasses.asdict(m) for m in marks]
        rows: list[tuple[int, int, float, float]] = []

        def store(db: Any) -> str:
            if not built:
                raise InvalidError("marks", "no edge was walked between two consecutive marks")
            for edge_id, es in sorted(built.items()):
                r = repo.add_map_version(db, edge_id, es.arrays(), author=viewer.username,
                                         created_by_id=viewer.user_id, source="survey",
                                         reason=f"survey recorded in the dashboard "
                                                f"(session #{sid})",
                                         source_session_id=sid,
                                         details={**es.details, "marks": mark_rows})  # fmt: skip
                rows.append((edge_id, r.version, es.map.s_m[-1] if len(es.map) else 0.0,
                             float(np.mean(es.map.quality))))  # fmt: skip
            return (f"Built {len(rows)} edge map(s) from session #{sid}: "
                    + ", ".join(f"edge #{e} v{v}" for e, v, _, _ in rows))

        if not self.v.change("Build map", store):
            return
        self.session_id = None
        for h in (self.gui_mark, self.gui_undo, self.gui_stop):
            h.disabled = True
        self.gui_state.content = "_no survey running_"
        self.gui_result.content = "**Built:**\n" + "\n".join(
            f"- edge #{e}: v{v}, {length:.1f} m, mean quality {q:.2f}" for e, v, length, q in rows
        )
        self.v.show_map(rows[0][0])

    # -- per frame -------------------------------------------------------------------------
    def frame(self) -> None:
        sid = self.session_id
        if sid is None:
            return
        s = next((x for x in self.v.d.snapshot() if x.session_id == sid), None)
        conn = s.connection(_monotonic()) if s is not None else "waiting for the device"
        t = f", device time {s.pose['t_s']:.1f} s" if s is not None and s.pose else ""
        text = f"Survey: session **#{sid}** — {conn}{t}; {len(self.marks)} mark(s)"
        if text != self.last_status:
            self.gui_state.content = text
            self.last_status = text


def _monotonic() -> float:
    import time

    return time.monotonic()


def _put_text(handle: Any, value: str) -> None:
    handle.value = value  # (viser's generic property setter defeats mypy)
