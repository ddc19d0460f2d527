"""The in-process live bus: a subscription gets a message exactly once when any of its patterns
matches the channel (fnmatch, as Redis's PSUBSCRIBE), however plain names and globs are mixed,
and nothing after it has left. The bus indexes plain names; this holds it to the plain rule."""

from __future__ import annotations

import asyncio
import contextlib
import fnmatch

from hypothesis import given, settings
from hypothesis import strategies as st

from app.live import InProcessBus

CHANNELS = [f"session:{i}:{k}" for i in (1, 2, 12) for k in ("pose", "status", "guidance")]
PATTERNS = st.sampled_from(
    [*CHANNELS, "session:*:pose", "session:1*", "session:?:status", "*", "session:[12]:pose",
     "other:1"]  # fmt: skip
)


@settings(max_examples=60, deadline=None)
@given(
    subs=st.lists(st.lists(PATTERNS, min_size=1, max_size=3), min_size=1, max_size=6),
    published=st.lists(st.sampled_from(CHANNELS), min_size=1, max_size=12),
    leave=st.integers(min_value=0, max_value=5),
)
def test_each_subscription_gets_what_its_patterns_match_once(
    subs: list[list[str]], published: list[str], leave: int
) -> None:
    async def run() -> list[list[str]]:
        bus = InProcessBus()
        got: list[list[str]] = []
        async with contextlib.AsyncExitStack() as stack:
            handles = [await stack.enter_async_context(bus.subscribe(*p)) for p in subs]
            gone = leave if leave < len(subs) else None
            if gone is not None:  # one subscription leaves before anything is published
                async with bus.subscribe(*subs[gone]) as early:
                    pass
                handles[gone] = early
            for i, ch in enumerate(published):
                await bus.publish(ch, {"i": i})
            for h in handles:
                queue = h.queue  # type: ignore[attr-defined]
                got.append([queue.get_nowait()[0] for _ in range(queue.qsize())])
        return got

    got = asyncio.run(run())
    for i, (patterns, seen) in enumerate(zip(subs, got, strict=True)):
        if leave < len(subs) and i == leave:
            assert seen == []
            continue
        want = [ch for ch in published if any(fnmatch.fnmatchcase(ch, p) for p in patterns)]
        assert seen == want, (patterns, seen, want)
