"""The state of the machine a benchmark runs on, printed beside its figures.

On a virtual machine whose memory the host backs lazily (as on this project's machine type,
a microVM), the first time a guest page is ever touched costs the host's fault as well as
the guest's: measured right after boot, 100 MB of new numpy array took 0.27 s to fault in,
0.023-0.025 s once the guest had touched that memory before. Every ``process`` run
allocates ~250 MB of fresh memory, so the figures of a machine booted minutes ago are
inflated (the default variant on one core: 1.05-1.2 s warm before, 0.77-0.79 s after the
guest's memory had been touched once).

:func:`fresh_memory_ms_per_mb` measures the fault-in rate of a new allocation so that a
report says which state it was taken in; :func:`prefault` touches most of the free memory
once (``--prefault`` of the benchmarks), which a long-running machine has done already.
"""

from __future__ import annotations

import mmap
import os
import subprocess
import sys
import time
from pathlib import Path

PAGE = mmap.PAGESIZE
SLOW_MS_PER_MB = 1.0  # above this, the report warns (~0.4 ms/MB measured here once memory had been touched)


CPU_FIELDS = ("user", "system", "idle", "iowait", "steal")


def cpu_times() -> dict[str, float] | None:
    """Machine-wide CPU seconds so far, summed over all CPUs, from the ``cpu`` line of
    ``/proc/stat`` (Linux, proc(5): user, nice, system, idle, iowait, irq, softirq, steal,
    in clock ticks): ``user`` (user + nice), ``system`` (system + irq + softirq), ``idle``,
    ``iowait`` (idle with I/O outstanding) and ``steal`` (time the hypervisor ran something
    else while this guest's CPU wanted to run). None where there is no ``/proc/stat``.
    Subtract two readings for the CPU time spent during a run: work (user, system), the
    CPUs left idle, and what the host took."""
    try:
        with open("/proc/stat") as f:
            first = f.readline().split()
    except OSError:
        return None
    if not first or first[0] != "cpu":
        return None
    v = [int(x) for x in first[1:9]]
    v += [0] * (8 - len(v))  # (older kernels have fewer fields)
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, idle, iowait, irq, softirq, steal = v[:8]
    return {"user": (user + nice) / hz, "system": (system + irq + softirq) / hz, "idle": idle / hz,
            "iowait": iowait / hz, "steal": steal / hz}


def fresh_memory_ms_per_mb(mb: int = 128) -> float:
    """Milliseconds per MB to fault in ``mb`` MB of new anonymous memory (one write per page)."""
    n = mb << 20
    m = mmap.mmap(-1, n, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    try:
        ones = b"\x01" * len(range(0, n, PAGE))
        mv = memoryview(m)
        t = time.perf_counter()
        mv[::PAGE] = ones
        dt = time.perf_counter() - t
        mv.release()
        return dt * 1e3 / mb
    finally:
        m.close()


def mem_available_mb() -> int:
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) // 1024
    raise RuntimeError("/proc/meminfo has no MemAvailable line")


def prefault(fraction: float = 0.75, chunk_mb: int = 1024) -> tuple[int, float]:
    """Touch ``fraction`` of the available memory once, in a child process, then free it.

    Returns (MB touched, seconds). Every chunk is kept until the end so that the guest
    hands out distinct pages, not the same freed ones again. A child does it because Linux
    keeps a process's peak resident size across fork and exec: the benchmarks' children
    would report it as theirs.
    """
    t = time.perf_counter()
    code = f"import machine; print(machine._touch({fraction!r}, {chunk_mb!r}))"
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parent,
                         capture_output=True, text=True, check=True).stdout
    return int(out.split()[-1]), time.perf_counter() - t


def _touch(fraction: float, chunk_mb: int) -> int:
    total = int(mem_available_mb() * fraction)
    held = []
    try:
        done = 0
        while done < total:
            mb = min(chunk_mb, total - done)
            m = mmap.mmap(-1, mb << 20, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
            # one byte per page, written through a memoryview slice with a step: the page
            # faults are the cost, not the Python loop
            mv = memoryview(m)
            mv[::PAGE] = b"\x01" * len(range(0, mb << 20, PAGE))
            mv.release()
            held.append(m)
            done += mb
    finally:
        for m in held:
            m.close()
    return total


def describe(rate_ms_per_mb: float) -> str:
    s = f"fresh memory faults in at {rate_ms_per_mb:.2f} ms/MB"
    if rate_ms_per_mb > SLOW_MS_PER_MB:
        s += (" (slow: the host is backing this machine's memory for the first time; the figures "
              "are inflated until it has been touched once, see --prefault)")
    return s
