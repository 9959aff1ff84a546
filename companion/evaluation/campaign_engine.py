"""Where a campaign's flights run: a local process pool or Ray (local or a cluster).

Both engines take :class:`FlightTask` s and yield ``(task, FlightResult)`` as each flight
finishes, in whatever order they finish; each flight is
:func:`companion.evaluation.evaluate.run_flight` in a worker process of its own (its own plant,
its own free ports). A worker that dies (a crash in native code, a kill) gives that flight a
failed result, and the campaign goes on; closing the engine (also on Ctrl-C) stops every
flight still running, and so its plant (each plant ends with its worker: PR_SET_PDEATHSIG).

- ``local``: ``jobs`` spawned worker processes, reused, each flying one flight at a time; a dead
  worker is replaced.
- ``ray``: one Ray task per flight (``num_cpus=1``, no Ray retries: the flight's own
  ``retries`` apply). Without ``address`` a local Ray instance with ``num_cpus=jobs`` is started
  (and shut down at the end); with ``address`` (``ray start --head`` prints it) the flights go
  to that cluster, at most ``jobs`` at a time if given, else as many as it has CPUs.
"""

from __future__ import annotations

import importlib
import logging
import multiprocessing
import multiprocessing.connection
import signal
from pathlib import Path
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from companion.evaluation.cases import FlightResult, FlightSpec

__all__ = ["FlightTask", "Engine", "EngineUnavailable", "LocalEngine", "RayEngine",
           "RAY_INSTALL_HINT", "ray_available", "choose_engine", "make_engine", "fly_task"]

RAY_INSTALL_HINT = ("Ray is not installed: pip install 'px4-mpc-companion[campaign]' (or "
                    "pip install 'ray>=2.9'), or use --engine local")


@dataclass(frozen=True)
class FlightTask:
    """One flight for an engine: the spec, where its logs go, and its retries."""

    key: str
    spec: FlightSpec
    log_dir: str
    retries: int = 1


class Engine(Protocol):
    name: str

    def results(self, tasks: Iterable[FlightTask]) -> Iterator[tuple[FlightTask, FlightResult]]:
        ...

    def close(self) -> None:
        ...


class EngineUnavailable(RuntimeError):
    """The engine asked for cannot run here (the message says how to get it)."""


def fly_task(task: FlightTask) -> FlightResult:
    """Fly one task in this (worker) process: its plant ends with this process."""
    from companion.evaluation.evaluate import run_flight
    from companion.link.plant_process import end_with_parent

    end_with_parent()
    return run_flight(task.spec, task.log_dir, retries=task.retries)


def _failed(task: FlightTask, why: str) -> FlightResult:
    """A flight whose worker died: its row points at whatever logs it left."""
    logs = {kind: Path(task.log_dir) / f"{task.spec.run_id}.{kind}.csv" for kind in ("flight", "truth")}
    return FlightResult(task.spec, f"error: {why}", 0.0,
                        flight_log=str(logs["flight"]) if logs["flight"].exists() else "",
                        truth_log=str(logs["truth"]) if logs["truth"].exists() else "",
                        summary={"retried": [], "attempts": 1})


def _local_worker(conn: multiprocessing.connection.Connection) -> None:
    # Ctrl-C is the campaign's to handle: it stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from companion.link.plant_process import end_with_parent

    end_with_parent()
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        conn.send(fly_task(task))


class LocalEngine:
    """``jobs`` worker processes on this machine (spawned, so nothing of the campaign's state is
    inherited)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError("jobs must be >= 1")
        self.jobs = jobs
        self._ctx = multiprocessing.get_context("spawn")
        self._workers: list[dict[str, Any]] = []

    def _start_worker(self) -> dict[str, Any]:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_local_worker, args=(child,), daemon=True,
                                 name="campaign-worker")
        proc.start()
        child.close()
        worker = {"proc": proc, "conn": parent, "task": None}
        self._workers.append(worker)
        return worker

    def _retire(self, worker: dict[str, Any]) -> None:
        self._workers.remove(worker)
        worker["conn"].close()
        worker["proc"].join(timeout=1.0)

    def results(self, tasks: Iterable[FlightTask]) -> Iterator[tuple[FlightTask, FlightResult]]:
        queue = deque(tasks)
        for _ in range(min(self.jobs, len(queue))):
            self._start_worker()
        idle = list(self._workers)
        while True:
            while idle and queue:
                worker = idle.pop()
                worker["task"] = queue.popleft()
                worker["conn"].send(worker["task"])
            busy = [w for w in self._workers if w["task"] is not None]
            if not busy:
                break
            handles = {}
            for w in busy:
                handles[w["conn"]] = w
                handles[w["proc"].sentinel] = w
            ready = multiprocessing.connection.wait(list(handles))
            done: list[dict[str, Any]] = []
            for handle in ready:
                w = handles[handle]
                if w in done:
                    continue
                task = w["task"]
                try:
                    result = w["conn"].recv() if w["conn"].poll() else None
                except (EOFError, OSError):
                    result = None
                if result is None and w["proc"].is_alive():
                    continue  # the sentinel fired late or the pipe had nothing yet
                done.append(w)
                w["task"] = None
                if result is None:  # the worker died with the flight
                    w["proc"].join(timeout=1.0)
                    code = w["proc"].exitcode
                    self._retire(w)
                    result = _failed(task, f"worker process died (exit code {code})")
                    if queue:
                        idle.append(self._start_worker())
                else:
                    idle.append(w)
                yield task, result
        for w in list(self._workers):
            try:
                w["conn"].send(None)
            except (OSError, BrokenPipeError):
                pass

    def close(self) -> None:
        """Stop every worker (a flight still running ends with it, its plant with it)."""
        for w in self._workers:
            if w["proc"].is_alive() and w["task"] is not None:
                w["proc"].terminate()
            else:
                try:
                    w["conn"].send(None)        # an idle worker waits for work: let it go now
                except (OSError, BrokenPipeError):
                    pass
        for w in list(self._workers):
            w["proc"].join(timeout=5.0)
            if w["proc"].is_alive():
                w["proc"].kill()
                w["proc"].join(timeout=5.0)
            w["conn"].close()
        self._workers.clear()


def ray_available() -> bool:
    """Whether ``import ray`` works here."""
    try:
        importlib.import_module("ray")
    except ImportError:
        return False
    return True


def _ray_fly(task: FlightTask) -> FlightResult:
    return fly_task(task)


class RayEngine:
    """Flights as Ray tasks, on a local Ray instance or on a cluster (``address``)."""

    name = "ray"

    def __init__(self, jobs: int | None, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise EngineUnavailable(RAY_INSTALL_HINT) from None
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            common = dict(log_to_driver=False, logging_level=logging.WARNING,
                          configure_logging=False)
            if address:
                ray.init(address=address, **common)
            else:
                ray.init(num_cpus=jobs or 1, include_dashboard=False, **common)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.window = max(1, jobs or cpus)
        """Flights in flight at once."""
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_fly)
        self._pending: dict[Any, FlightTask] = {}

    def results(self, tasks: Iterable[FlightTask]) -> Iterator[tuple[FlightTask, FlightResult]]:
        ray = self._ray
        queue = deque(tasks)
        while queue or self._pending:
            while queue and len(self._pending) < self.window:
                task = queue.popleft()
                self._pending[self._remote.remote(task)] = task
            # short waits: Python sees a Ctrl-C only between them
            done, _ = ray.wait(list(self._pending), num_returns=1, timeout=0.5)
            for ref in done:
                task = self._pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # a task that died: WorkerCrashedError, ...
                    text = str(exc).strip().splitlines()
                    result = _failed(task, f"Ray task failed: {type(exc).__name__}"
                                     + (f": {text[0][:200]}" if text else ""))
                yield task, result

    def close(self) -> None:
        """Cancel what is still running (force: its worker and plant end) and, if this engine
        started Ray, shut it down."""
        for ref in list(self._pending):
            try:
                self._ray.cancel(ref, force=True)
            except Exception:
                pass
        self._pending.clear()
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def choose_engine(requested: str | None, have_ray: bool) -> tuple[str, str]:
    """(engine, note): ``requested`` if given, else Ray when it is installed, else local (the
    note says why). Raises EngineUnavailable for ``ray`` without Ray."""
    if requested == "ray" and not have_ray:
        raise EngineUnavailable(RAY_INSTALL_HINT)
    if requested in ("ray", "local"):
        return requested, ""
    if requested is not None:
        raise ValueError(f"unknown engine {requested!r} (ray or local)")
    if have_ray:
        return "ray", ""
    return "local", "Ray is not installed: flying on a local process pool (--engine local)"


def make_engine(name: str, jobs: int | None, address: str | None = None) -> Engine:
    """The engine ``name`` (``ray`` or ``local``) with ``jobs`` workers."""
    if name == "ray":
        return RayEngine(jobs, address)
    return LocalEngine(jobs or 1)
