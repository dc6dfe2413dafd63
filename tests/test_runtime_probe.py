"""runtime=auto's probe on a busy machine: rotated rounds, spread check, conditions on record, when to re-measure."""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from model.runtime import auto as auto_runtime
from model.runtime.auto import Candidate
from model.runtime.machine_load import MachineLoad

FAST, SLOW = Candidate("onnxruntime", "fp32"), Candidate("torch", "fp32")
OPTIONS = [SLOW, FAST]  # the slow one listed first: the pick is not the listing order


class MatmulRuntime:
    """A stand-in runtime doing a fixed number of single-core matrix products per run."""

    def __init__(self, products: int, log: list[str] | None = None, name: str = "") -> None:
        self.products, self.log, self.name = products, log, name
        self.matrix = np.random.default_rng(0).random((160, 160))

    def run(self, batch: np.ndarray) -> np.ndarray:
        if self.log is not None:
            self.log.append(self.name)
        for _ in range(self.products):
            self.matrix = np.tanh(self.matrix @ self.matrix)
        return batch


def make_matmul(option: Candidate) -> MatmulRuntime:
    return MatmulRuntime(1 if option == FAST else 6)


@pytest.fixture
def neighbours() -> Iterator[list[subprocess.Popen]]:
    """A busy-loop process per core: the machine a test suite or a batch job leaves a probe."""
    spin = "print('spinning', flush=True)\nwhile True: pass"
    spinners = [
        subprocess.Popen([sys.executable, "-c", spin], stdout=subprocess.PIPE, text=True)
        for _ in range(os.cpu_count() or 1)
    ]
    for spinner in spinners:  # busy before the probe starts: an interpreter still starting (reading a cold venv
        spinner.stdout.readline()  # from disk) takes no CPU, and a probe of tiny matmuls is over by then
    yield spinners
    for spinner in spinners:
        spinner.kill()
        spinner.wait()


def test_probe_beside_a_busy_neighbour_is_recorded_as_such_and_measured_again_once_quiet(
    neighbours: list[subprocess.Popen], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    record_file = tmp_path / "probe-busy.json"
    _, reason = auto_runtime.cached_probe(make_matmul, OPTIONS, record_file, input_size=8)
    record = json.loads(record_file.read_text())
    # the pick still goes to the runtime doing a sixth of the work: rotated interleaved rounds share the load
    assert record["winner"] == str(FAST) and reason.startswith(f"{FAST} was fastest")
    assert record["reliable"] is False
    assert record["unreliable"][0].startswith("other processes used")
    assert record["conditions"]["load"]["others_cpu_share"] > auto_runtime.BUSY_SHARE
    assert "busy machine" in reason

    # still busy: a new probe would be no better, so the record is used (and says how it was measured)
    probed: list[int] = []
    real_probe = auto_runtime.probe
    monkeypatch.setattr(auto_runtime, "probe", lambda *a, **k: probed.append(1) or real_probe(*a, **k))
    _, again = auto_runtime.cached_probe(make_matmul, OPTIONS, record_file, input_size=8)
    assert probed == [] and "remembered from" in again and "busy machine" in again

    # the neighbour gone (this machine may be shared, so its quiet reading is given): measured again
    for spinner in neighbours:
        spinner.kill()
    monkeypatch.setattr(auto_runtime, "load_now", lambda: MachineLoad(0.0, 0.0, 0.3, 2))
    _, quiet = auto_runtime.cached_probe(make_matmul, OPTIONS, record_file, input_size=8)
    assert probed == [1] and "measured again: the record came from a busy or noisy probe" in quiet


class FakeClock:
    """Time that only the stand-in runtimes advance: spreads without wall-clock noise."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class SteppingRuntime:
    def __init__(self, clock: FakeClock, steps_ms: list[float], log: list[str], name: str) -> None:
        self.clock, self.steps, self.log, self.name, self.calls = clock, steps_ms, log, name, 0

    def run(self, batch: np.ndarray) -> np.ndarray:
        self.clock.now += self.steps[self.calls % len(self.steps)] / 1000.0
        self.calls += 1
        self.log.append(self.name)
        return batch


def fake_probe(monkeypatch: pytest.MonkeyPatch, steps: dict[Candidate, list[float]]):
    monkeypatch.setattr(auto_runtime, "read_cpu_times", lambda: None)  # no load reading: only the spread judges
    clock, log = FakeClock(), []
    built = {option: SteppingRuntime(clock, ms, log, str(option)) for option, ms in steps.items()}
    _, result = auto_runtime.probe(built.__getitem__, list(steps), input_size=8, clock=clock)
    return result, log


def test_steady_times_settle_in_one_pass_with_every_candidate_leading_some_round(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    third = Candidate("openvino", "fp32")
    result, log = fake_probe(monkeypatch, {SLOW: [40.0], FAST: [20.0], third: [30.0]})
    assert result.winner == FAST and result.reliable and result.rounds == auto_runtime.PROBE_REPEATS
    timed = log[auto_runtime.PROBE_WARMUP * 3 :]
    leaders = {timed[i] for i in range(0, len(timed), 3)}
    assert leaders == {str(SLOW), str(FAST), str(third)}  # rotated: no runtime always runs after another


def test_spread_out_times_add_rounds_and_leave_the_record_unreliable(monkeypatch: pytest.MonkeyPatch) -> None:
    result, _ = fake_probe(monkeypatch, {SLOW: [40.0], FAST: [10.0, 30.0, 12.0, 35.0]})
    assert result.rounds == auto_runtime.PROBE_MAX_ROUNDS  # kept measuring, then gave up at the cap
    assert not result.reliable and result.unreliable == [f"{FAST} times spread {result.spreads[FAST]:.0%}"]
    assert result.as_record()["reliable"] is False


def test_a_trusted_record_older_than_a_month_is_measured_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(auto_runtime, "read_cpu_times", lambda: None)
    record_file = tmp_path / "probe-old.json"
    old = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=45)
    record = {"winner": str(SLOW), "reason": "x", "measured_at": old.isoformat(timespec="seconds"), "reliable": True}
    record_file.write_text(json.dumps(record))
    _, reason = auto_runtime.cached_probe(make_matmul, OPTIONS, record_file, input_size=8)
    assert "measured again: the record is 45 days old" in reason
    assert json.loads(record_file.read_text())["measured_at"] != record["measured_at"]
