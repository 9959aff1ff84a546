"""What this machine allows a Python control loop: the flight loop's timing without the flight.

An asyncio loop ticks on the flight loop's grid (``companion.link.clock.TickGrid``: a late tick
runs for the latest tick due and skips the ones missed) and each tick hands ``work_s`` of numpy
work to a worker thread and waits for it, as the flight loop hands its solve to the controller
thread.
A tick that finishes after the next one was due has missed its deadline. No vehicle, link,
controller or log is involved, so what this loop misses is the host's (scheduling, timers, other
tenants of a virtual machine), and what the flight loop misses beyond it is the companion's own.
A benchmark (``companion bench --loop-floor SECONDS``), not a test.
"""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from companion.link.clock import TickGrid


def _busy(work_s: float) -> None:
    """About ``work_s`` of numpy work (small matrix products), on the calling thread."""
    a = np.full((40, 40), 1.0 / 40.0)
    start = time.perf_counter()
    while time.perf_counter() - start < work_s:
        a @ a


async def _run(seconds: float, rate_hz: float, work_s: float) -> dict:
    loop = asyncio.get_running_loop()
    dt = 1.0 / rate_hz
    late_ms, missed = [], 0
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="loop-floor") as worker:
        start = time.monotonic()
        grid = TickGrid(start, dt)
        while grid.next_s < start + seconds - 1e-9:
            await asyncio.sleep(max(0.0, grid.next_s - time.monotonic()))
            now = time.monotonic()
            late_ms.append((now - grid.take(now)) * 1e3)
            await loop.run_in_executor(worker, _busy, work_s)
            missed += time.monotonic() > grid.next_s
    late = np.array(late_ms)
    return {"seconds": seconds, "rate_hz": rate_hz, "work_ms": work_s * 1e3, "ticks": int(late.size),
            "skipped_ticks": int(round(seconds * rate_hz)) - int(late.size),
            "missed_deadlines": int(missed),
            "wake_late_ms_p50": float(np.percentile(late, 50)),
            "wake_late_ms_p99": float(np.percentile(late, 99)),
            "wake_late_ms_max": float(late.max())}


def loop_floor(seconds: float, rate_hz: float = 100.0, work_s: float = 0.001) -> dict:
    """Run the bare loop for ``seconds`` of wall time at ``rate_hz`` with ``work_s`` of work per
    tick; returns ticks run, ticks skipped, missed deadlines and the wake-up lateness (ms)."""
    if not (seconds > 0.0 and rate_hz > 0.0 and work_s >= 0.0):
        raise ValueError(f"need seconds > 0, rate_hz > 0, work_s >= 0; got {seconds!r}, "
                         f"{rate_hz!r}, {work_s!r}")
    return asyncio.run(_run(seconds, rate_hz, work_s))


def floor_line(f: dict) -> str:
    """One line of figures for the terminal."""
    return (f"bare loop at {f['rate_hz']:g} Hz, {f['work_ms']:g} ms of work per tick in a worker "
            f"thread, {f['seconds']:g} s: {f['ticks']} ticks ({f['skipped_ticks']} skipped), "
            f"missed deadlines {f['missed_deadlines']}, wake-up late ms p50 "
            f"{f['wake_late_ms_p50']:.2f} p99 {f['wake_late_ms_p99']:.2f} max "
            f"{f['wake_late_ms_max']:.1f}")
