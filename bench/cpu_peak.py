"""The CPU's fp32 peak, cores × FMA units × vector width × 2 × clock, and where each factor came from.

Only the vector width and the core count can be read from the machine (/proc/cpuinfo flags, lscpu's
threads per core, the affinity mask); FMA units per core come from the vendors' microarchitecture
documentation by CPU family, and the clock is /proc/cpuinfo's ``cpu MHz`` (nominal under a
hypervisor: all-core boost above it makes the true peak higher and the reported fraction an upper bound).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from model.runtime.cpu_features import available_cpus, cpu_flags


@dataclass(frozen=True)
class Peak:
    cores: int
    fma_units: int
    fp32_lanes: int
    clock_ghz: float
    sources: dict[str, str]

    @property
    def gflops(self) -> float:
        return self.cores * self.fma_units * self.fp32_lanes * 2 * self.clock_ghz

    def describe(self) -> str:
        parts = "; ".join(f"{name}: {source}" for name, source in self.sources.items())
        return (
            f"fp32 peak {self.gflops:.1f} GFLOP/s = {self.cores} cores × {self.fma_units} FMA units × "
            f"{self.fp32_lanes} lanes × 2 × {self.clock_ghz:.3f} GHz ({parts})"
        )


def _cpuinfo_field(name: str) -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":", 1)[0].strip() == name:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def _threads_per_core() -> int:
    if shutil.which("lscpu"):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Thread(s) per core:"):
                return int(line.split(":")[1])
    return 1


def fma_units(vendor: str, family: int, flags: frozenset[str]) -> tuple[int, str]:
    """256-bit-equivalent FMA pipes per core for AVX2 work, by documented microarchitecture."""
    if "fma" not in flags:
        return 1, "no FMA flag: one multiply and one add pipe counted as one FMA"
    if vendor == "AuthenticAMD":
        if family == 0x17:  # Zen, Zen+, Zen 2
            return 2, "AMD family 17h (Zen/Zen 2): two FMA pipes (FP0, FP1), AMD software optimization guide"
        if family in (0x19, 0x1A):  # Zen 3, Zen 4, Zen 5
            return 2, f"AMD family {family:x}h (Zen 3/4/5): two FMA pipes (FP0, FP1), AMD software optimization guide"
    if vendor == "GenuineIntel":
        return 2, "Intel core since Haswell: two FMA ports (0, 1; 0+5 for AVX-512 on Gold/Platinum) — assumed"
    return 2, f"vendor {vendor or '?'} family {family}: two FMA units assumed"


def fp32_peak(threads: int | None = None, clock_ghz: float | None = None, units: int | None = None) -> Peak:
    flags = cpu_flags()
    vendor, family = _cpuinfo_field("vendor_id"), int(_cpuinfo_field("cpu family") or 0)
    sources: dict[str, str] = {}
    per_core = _threads_per_core()
    cores = max(1, available_cpus() // per_core)
    sources["cores"] = f"{available_cpus()} usable CPUs / {per_core} thread(s) per core (affinity, cgroup, lscpu)"
    if threads and threads < cores:
        cores = threads
        sources["cores"] += f", capped at the {threads} threads used"
    if "avx512f" in flags:
        lanes, sources["lanes"] = 16, "avx512f in /proc/cpuinfo flags: 512-bit, 16 fp32"
    elif "avx2" in flags or "avx" in flags:
        lanes, sources["lanes"] = 8, "avx2/avx in /proc/cpuinfo flags, no avx512f: 256-bit, 8 fp32"
    else:
        lanes, sources["lanes"] = 4, "SSE only: 128-bit, 4 fp32"
    if units is None:
        units, sources["FMA units"] = fma_units(vendor, family, flags)
    else:
        sources["FMA units"] = "given on the command line"
    if clock_ghz is None:
        mhz = float(_cpuinfo_field("cpu MHz") or 0) or 2000.0
        clock_ghz = mhz / 1000.0
        sources["clock"] = "/proc/cpuinfo cpu MHz (nominal; boost not counted)"
    else:
        sources["clock"] = "given on the command line"
    return Peak(cores, units, lanes, clock_ghz, sources)
