"""The bundled-plant launcher: a companion that dies must not leave a simulated vehicle running
(Linux: the parent-death signal)."""

import os
import subprocess
import sys
import time

CHILD = """
import asyncio, os
from companion.plant_process import PlantProcess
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
