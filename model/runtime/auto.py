"""``runtime=auto``: pick the fastest runtime for this machine by a short measured probe at start-up.

The fastest configuration depends on the CPU (OpenVINO fp32 led torch by 1.5-2× on an AVX-512 CPU
without AMX; bf16 was 2× faster on an AMX CPU and 2-4× slower without hardware bf16), so no fixed
rule is right everywhere. Candidates are built from a rule (what is installed, what the hardware
supports), then timed round-robin on the same zero batch; the lowest median wins.
"""

from __future__ import annotations

import logging
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.errors import FishDreamerError
from model.runtime import Runtime
from model.runtime.cpu_features import has_hardware_bf16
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
    make: Callable[[Candidate], Runtime], options: list[Candidate], input_size: int, batch_size: int = 1
) -> tuple[Runtime, str]:
    """Build every candidate, time them round-robin, keep the fastest; returns it and why it won."""
    batch = np.zeros((batch_size, 3, input_size, input_size), dtype=np.float32)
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
    return built[best], reason
