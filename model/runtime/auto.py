"""``runtime=auto``: pick the fastest runtime for this machine by a short measured probe at start-up.

The fastest configuration depends on the CPU (OpenVINO fp32 led torch by 1.5-2× on an AVX-512 CPU
without AMX; bf16 was 2× faster on an AMX CPU and 2-4× slower without hardware bf16), so no fixed
rule is right everywhere. Candidates are built from a rule (what is installed, what the hardware
supports), then timed in interleaved rounds (order rotated each round) on the same zero batch; the
lowest median wins. While the leaders' times are spread out, more rounds follow (up to a cap).

The probe records its conditions: how much CPU other processes took meanwhile, the rounds and spreads.
A probe beside a busy neighbour ranks the runtimes by how they share a core (one measured ranking put
ONNX Runtime first at 127.5 vs OpenVINO 169.7 ms under a test suite; quiet, OpenVINO led 44.5 vs 64.1),
so such a record is measured again at the next start that finds the machine quiet, and any record is
measured again once it is older than a month.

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
from model.runtime.machine_load import MachineLoad, load_between, load_now, read_cpu_times
from model.runtime.openvino_runtime import openvino_available

log = logging.getLogger(__name__)

PROBE_WARMUP = 2  # the first runs compile kernels / allocate; never timed
PROBE_REPEATS = 5  # rounds in a first pass; more passes follow while the leaders' times are spread out
PROBE_MAX_ROUNDS = 15
SPREAD_LIMIT = 0.15  # (q3 - q1) / median above this: the times are noise, not the runtime
BUSY_SHARE = 0.2  # others took over a fifth of the machine's CPU: the ranking is the neighbour's, not ours
MAX_RECORD_AGE = datetime.timedelta(days=30)  # drivers, microcode and kernels change under a record


@dataclass(frozen=True)
class Candidate:
    runtime: str
    precision: str

    def __str__(self) -> str:
        return f"{self.runtime} {self.precision}"


@dataclass(frozen=True)
class ProbeResult:
    """The winner and everything a later start needs to judge whether to believe it."""

    winner: Candidate
    reason: str
    medians_ms: dict[Candidate, float]
    spreads: dict[Candidate, float]
    rounds: int
    load: MachineLoad | None
    unreliable: list[str]

    @property
    def reliable(self) -> bool:
        return not self.unreliable

    def as_record(self) -> dict:
        return {
            "winner": str(self.winner),
            "reason": self.reason,
            "measured_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "reliable": self.reliable,
            "unreliable": self.unreliable,
            "conditions": {
                "rounds": self.rounds,
                "ms_per_frame": {str(c): round(ms, 2) for c, ms in self.medians_ms.items()},
                "spread": {str(c): round(s, 3) for c, s in self.spreads.items()},
                "load": self.load.as_record() if self.load else None,
            },
        }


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


def _spread(values: list[float]) -> float:
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return (q3 - q1) / statistics.median(values)


def _time_rounds(
    built: dict[Candidate, Runtime],
    batch: np.ndarray,
    times: dict[Candidate, list[float]],
    rounds: range,
    clock: Callable[[], float],
) -> None:
    order = list(built)
    for round_index in rounds:  # interleaved, order rotated: a burst of load and cache warmth hit every candidate
        shift = round_index % len(order)
        for option in order[shift:] + order[:shift]:
            started = clock()
            built[option].run(batch)
            times[option].append(clock() - started)


def _leaders_spread(times: dict[Candidate, list[float]]) -> dict[Candidate, float]:
    medians = {option: statistics.median(values) for option, values in times.items()}
    leaders = sorted(medians, key=medians.__getitem__)[:2]  # only the winner and runner-up decide the pick
    return {option: _spread(times[option]) for option in leaders}


def probe(
    make: Callable[[Candidate], Runtime],
    options: list[Candidate],
    input_size: int,
    batch_size: int = 1,
    input_channels: int = 3,
    clock: Callable[[], float] = time.perf_counter,
) -> tuple[Runtime, ProbeResult]:
    """Build every candidate, time them in rotated interleaved rounds, keep the fastest; it and how sure we are."""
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
    started = read_cpu_times()
    rounds = 0
    while True:
        _time_rounds(built, batch, times, range(rounds, rounds + PROBE_REPEATS), clock)
        rounds += PROBE_REPEATS
        spreads = _leaders_spread(times) if len(built) > 1 else {}
        if all(s <= SPREAD_LIMIT for s in spreads.values()) or rounds >= PROBE_MAX_ROUNDS:
            break
    load = load_between(started, read_cpu_times())
    medians = {option: statistics.median(values) * 1000.0 / batch_size for option, values in times.items()}
    best = min(medians, key=medians.__getitem__)
    unreliable = [f"{option} times spread {s:.0%}" for option, s in spreads.items() if s > SPREAD_LIMIT]
    if load is not None and load.others_share > BUSY_SHARE:
        unreliable.insert(0, f"other processes used {load.others_share:.0%} of the CPU")
    ranking = ", ".join(f"{option} {ms:.1f}" for option, ms in sorted(medians.items(), key=lambda kv: kv[1]))
    reason = (
        f"{best} was fastest in a start-up probe ({ranking} ms/frame at {input_size} px, batch {batch_size},"
        f" median of {rounds} interleaved rounds)"
    )
    if unreliable:
        reason += "; measured on a busy machine or with noisy times (" + "; ".join(unreliable) + ")"
    if failed:
        reason += "; not usable: " + "; ".join(failed)
    return built[best], ProbeResult(best, reason, medians, spreads, rounds, load, unreliable)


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


def _distrust(record: dict) -> str | None:
    """Why a remembered record should be measured again now, or None to believe it."""
    measured_at = datetime.datetime.fromisoformat(record["measured_at"])
    age = datetime.datetime.now(datetime.timezone.utc) - measured_at
    if age > MAX_RECORD_AGE:
        return f"the record is {age.days} days old"
    if record.get("reliable") is True:
        return None
    # a busy or noisy probe (or one from before probes noted their conditions): measure again once quiet
    now = load_now()
    if now is None or now.others_share <= BUSY_SHARE:
        return "the record came from a busy or noisy probe and the machine is quiet now"
    return None  # still busy: a new probe would be no better than the one on record


def cached_probe(
    make: Callable[[Candidate], Runtime],
    options: list[Candidate],
    cache_file: Path,
    input_size: int,
    input_channels: int = 3,
) -> tuple[Runtime, str]:
    """``probe``, or the winner a trustworthy probe with the same key recorded in ``cache_file``."""
    remeasure_because = ""
    try:
        record = json.loads(cache_file.read_text())
        winner = next(option for option in options if str(option) == record["winner"])
        distrust = _distrust(record)
        if distrust is None:
            runtime = make(winner)
            return runtime, f"{record['reason']} [remembered from {record['measured_at']} in {cache_file}]"
        remeasure_because = f" [measured again: {distrust}]"
    except (OSError, ValueError, KeyError, TypeError, StopIteration, FishDreamerError):
        pass  # no record, an unreadable one, or its winner no longer builds: measure
    runtime, result = probe(make, options, input_size, input_channels=input_channels)
    try:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        temporary = cache_file.with_suffix(f".{os.getpid()}.tmp")
        temporary.write_text(json.dumps(result.as_record(), indent=1) + "\n")
        temporary.replace(cache_file)  # atomic: replicas sharing a cache never read half a record
    except OSError as exc:
        log.warning("runtime auto: could not remember the probe in %s (%s); the next start probes", cache_file, exc)
    return runtime, result.reason + remeasure_because
