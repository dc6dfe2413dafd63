"""``runtime=auto``: pick the fastest runtime for this machine by a short measured probe at start-up.

The fastest configuration depends on the CPU (OpenVINO fp32 led torch by 1.5-2× on an AVX-512 CPU
without AMX; bf16 was 2× faster on an AMX CPU and 2-4× slower without hardware bf16), so no fixed
rule is right everywhere. Candidates are built from a rule (what is installed, what the hardware
supports), then timed round-robin on the same zero batch; the lowest median wins.

The winner is remembered in the cache folder (``FISHDREAMER_CACHE``) under a key of everything that
could change the answer (weights, CPU model and flags, thread count, runtime versions, candidates),
so a restarted replica on the same kind of machine starts without probing again; delete the file,
or name a runtime, to measure again.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import logging
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

from model.errors import FishDreamerError
from model.runtime import Runtime
from model.runtime.cpu_features import cpu_flags, cpu_model, has_hardware_bf16
from model.runtime.openvino_runtime import openvino_available

log = logging.getLogger(__name__)

PROBE_WARMUP = 2  # the first runs compile kernels / allocate; never timed
PROBE_REPEATS = 5


@dataclass(frozen=True)
class Candidate:
    runtime: str
    precision: str

    def __str__(self) -> str:
        return f"{self.runtime} {self.precision}"


def candidates(device: str, precision: str, *, cuda: bool) -> tuple[list[Candidate], list[str]]:
    """(what to probe, why others are left out). ``precision="auto"`` also tries bf16 where it is native."""
    skipped: list[str] = []
    precisions = ["fp32"] if precision == "auto" else [precision]
    if cuda and device != "cpu":
        if precision == "auto":
            precisions.append("fp16")
        return [Candidate("torch", p) for p in precisions], ["CUDA: torch only (the ONNX/OpenVINO paths are CPU)"]
    if precision == "auto":
        if has_hardware_bf16():
            precisions.append("bf16")
        else:
            skipped.append("bf16: no avx512_bf16/amx_bf16 in the CPU flags (emulated bf16 is slower)")
    if precision == "fp16":
        raise FishDreamerError("fp16 is not supported on the CPU; use fp32, bf16 or auto")
    found = []
    for p in precisions:
        found.append(Candidate("torch", p))
        if p == "fp32":
            found.append(Candidate("onnxruntime", p))
        if openvino_available():
            found.append(Candidate("openvino", p))
    if not openvino_available():
        skipped.append("openvino: not installed (the openvino extra)")
    return found, skipped


def probe(
    make: Callable[[Candidate], Runtime],
    options: list[Candidate],
    input_size: int,
    batch_size: int = 1,
    input_channels: int = 3,
) -> tuple[Runtime, Candidate, str]:
    """Build every candidate, time them round-robin, keep the fastest; returns it, which it is and why."""
    batch = np.zeros((batch_size, input_channels, input_size, input_size), dtype=np.float32)
    built: dict[Candidate, Runtime] = {}
    failed: list[str] = []
    for option in options:
        try:
            runtime = make(option)
            for _ in range(PROBE_WARMUP):
                runtime.run(batch)
        except FishDreamerError as exc:
            failed.append(f"{option}: {exc}")
            continue
        built[option] = runtime
    if not built:
        raise FishDreamerError("runtime auto: no runtime could be built: " + "; ".join(failed))
    times: dict[Candidate, list[float]] = {option: [] for option in built}
    for _ in range(PROBE_REPEATS):  # interleaved, so a burst of machine load hits every candidate
        for option, runtime in built.items():
            started = time.perf_counter()
            runtime.run(batch)
            times[option].append(time.perf_counter() - started)
    medians = {option: statistics.median(values) * 1000.0 / batch_size for option, values in times.items()}
    best = min(medians, key=medians.__getitem__)
    ranking = ", ".join(f"{option} {ms:.1f}" for option, ms in sorted(medians.items(), key=lambda kv: kv[1]))
    reason = (
        f"{best} was fastest in a start-up probe ({ranking} ms/frame at {input_size} px, batch {batch_size},"
        f" median of {PROBE_REPEATS})"
    )
    if failed:
        reason += "; not usable: " + "; ".join(failed)
    return built[best], best, reason


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "-"


def probe_key(weights_sha256: str, options: list[Candidate], device: str, threads: int | None) -> str:
    """A digest of everything that could change which candidate wins."""
    parts = {
        "weights": weights_sha256,
        "candidates": [str(option) for option in options],
        "device": device,
        "threads": threads or 0,
        "cpu": cpu_model(),
        "flags": sorted(cpu_flags()),
        "versions": {name: _version(name) for name in ("torch", "onnxruntime", "openvino")},
    }
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:20]


def cached_probe(
    make: Callable[[Candidate], Runtime],
    options: list[Candidate],
    cache_file: Path,
    input_size: int,
    input_channels: int = 3,
) -> tuple[Runtime, str]:
    """``probe``, or the winner a probe with the same key recorded in ``cache_file``."""
    try:
        record = json.loads(cache_file.read_text())
        winner = next(option for option in options if str(option) == record["winner"])
        runtime = make(winner)
        return runtime, f"{record['reason']} [remembered from {record['measured_at']} in {cache_file}]"
    except (OSError, ValueError, KeyError, StopIteration, FishDreamerError):
        pass  # no record, an unreadable one, or its winner no longer builds: measure
    runtime, winner, reason = probe(make, options, input_size, input_channels=input_channels)
    record = {
        "winner": str(winner),
        "reason": reason,
        "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    try:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        temporary = cache_file.with_suffix(f".{os.getpid()}.tmp")
        temporary.write_text(json.dumps(record, indent=1) + "\n")
        temporary.replace(cache_file)  # atomic: replicas sharing a cache never read half a record
    except OSError as exc:
        log.warning("runtime auto: could not remember the probe in %s (%s); the next start probes", cache_file, exc)
    return runtime, reason
