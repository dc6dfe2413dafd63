"""How much of the machine's CPU other processes took while we measured: /proc/stat minus our own CPU time.

A runtime probe that runs beside a busy neighbour ranks the runtimes by how they share a core, not by how
fast they are on the machine they will serve on, so the probe records what the neighbours took.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

_USER_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


@dataclass(frozen=True)
class CpuTimes:
    """One reading: wall clock, CPU seconds the whole machine spent busy (steal included), ours."""

    wall: float
    machine_busy: float
    steal: float
    own: float
    cpus: int


def read_cpu_times() -> CpuTimes | None:
    """Now; None where there is no /proc/stat (not Linux)."""
    try:
        lines = Path("/proc/stat").read_text().splitlines()
    except OSError:
        return None
    total = lines[0].split()
    if total[0] != "cpu":
        return None
    # user nice system idle iowait irq softirq steal (guest is already inside user)
    ticks = [int(value) for value in total[1:9]] + [0] * max(0, 9 - len(total))
    busy = ticks[0] + ticks[1] + ticks[2] + ticks[5] + ticks[6] + ticks[7]
    cpus = sum(1 for line in lines[1:] if line.startswith("cpu") and line[3:4].isdigit())
    own = os.times()
    return CpuTimes(time.monotonic(), busy / _USER_HZ, ticks[7] / _USER_HZ, own.user + own.system, max(1, cpus))


@dataclass(frozen=True)
class MachineLoad:
    """Between two readings: the fraction of the machine's CPU others used (steal counted as theirs)."""

    others_share: float
    steal_share: float
    seconds: float
    cpus: int

    def as_record(self) -> dict[str, float | int]:
        return {
            "others_cpu_share": round(self.others_share, 3),
            "steal_share": round(self.steal_share, 3),
            "seconds": round(self.seconds, 2),
            "cpus": self.cpus,
            "loadavg_1m": _loadavg(),
        }


def load_between(start: CpuTimes | None, end: CpuTimes | None) -> MachineLoad | None:
    if start is None or end is None or end.wall <= start.wall:
        return None
    capacity = (end.wall - start.wall) * end.cpus
    others = (end.machine_busy - start.machine_busy) - (end.own - start.own)
    steal = end.steal - start.steal
    return MachineLoad(
        min(1.0, max(0.0, others / capacity)), min(1.0, max(0.0, steal / capacity)), end.wall - start.wall, end.cpus
    )


def load_now(seconds: float = 0.3) -> MachineLoad | None:
    """What others take right now, sampled while this process sleeps."""
    start = read_cpu_times()
    time.sleep(seconds)
    return load_between(start, read_cpu_times())


def _loadavg() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return -1.0
