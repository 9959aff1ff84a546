"""The bundled-plant launcher: a companion that dies must not leave a simulated vehicle running
(Linux: the parent-death signal)."""

import os
import subprocess
import sys
import time

CHILD = """
import asyncio, os
from companion.link.plant_process import PlantProcess
async def main():
    async with PlantProcess(scenario="calm", speed_factor=1.0, seed=0, log_path=None) as plant:
        print(plant._proc.pid, flush=True)
        os._exit(3)  # dies without running any cleanup
asyncio.run(main())
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_the_plant_ends_when_the_process_that_started_it_dies():
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, timeout=30)
    assert out.returncode == 3, out.stderr
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 5.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = _alive(pid)
    if alive:
        os.kill(pid, 9)
    assert not alive, "the plant outlived the companion that started it"


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (ppid, command line) of every process."""
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
                with open(f"/proc/{entry}/cmdline", "rb") as f:
                    cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            except (FileNotFoundError, ProcessLookupError, IndexError):
                continue
            out[int(entry)] = (ppid, cmd)
    return out


def test_a_killed_evaluation_leaves_no_flight_behind(tmp_path):
    """`companion evaluate --jobs 2` flies in worker processes, each with its plant: killed
    (SIGKILL: no cleanup runs), the workers and their plants end too."""
    logs = tmp_path / "logs"
    scratch = tmp_path / "tmp"                  # its TMPDIR: with --logs it needs none
    scratch.mkdir()
    main = subprocess.Popen(
        [sys.executable, "-m", "companion", "evaluate", "--case", "paper-constant",
         "--controller", "mpc,lqr", "--checks", "none", "--jobs", "2", "--logs", str(logs),
         "--out", str(tmp_path / "out")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env={**os.environ, "TMPDIR": str(scratch)})
    try:
        deadline = time.monotonic() + 60.0
        plants: set[int] = set()
        while len(plants) < 2 and time.monotonic() < deadline and main.poll() is None:
            plants = {pid for pid, (_, cmd) in _processes().items()
                      if "sitl_plant" in cmd and str(logs) in cmd}
            time.sleep(0.1)
        assert len(plants) == 2, "the two flights did not start"
        procs = _processes()
        workers = {procs[p][0] for p in plants}
        assert all(procs[w][0] == main.pid for w in workers)  # each plant's parent is a worker
    finally:
        main.kill()
        main.wait(timeout=10)
    left = workers | plants
    deadline = time.monotonic() + 10.0
    while any(_alive(p) for p in left) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = [p for p in left if _alive(p)]
    for pid in alive:
        os.kill(pid, 9)
    assert not alive, f"outlived the evaluation: {[_processes().get(p) for p in alive]}"
    assert not [p for p in scratch.iterdir() if p.name.startswith("companion-evaluate-")]
