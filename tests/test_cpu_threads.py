"""Thread counts follow the cores a process may actually use (affinity mask, cgroup quota)."""

from __future__ import annotations

import os

import pytest

from model.runtime import cpu_features
from service.core import settings as settings_module
from service.core.settings import ServiceSettings


def test_available_cpus_respects_the_affinity_mask_and_a_cgroup_quota(monkeypatch: pytest.MonkeyPatch) -> None:
    assert 1 <= cpu_features.available_cpus() <= len(os.sched_getaffinity(0))
    monkeypatch.setattr(cpu_features.os, "sched_getaffinity", lambda _pid: {0, 1, 2, 3, 4, 5, 6, 7})
    monkeypatch.setattr(cpu_features, "_cgroup_cpu_limit", lambda: None)
    assert cpu_features.available_cpus() == 8
    monkeypatch.setattr(cpu_features, "_cgroup_cpu_limit", lambda: 1.5)  # a container with 1.5 CPUs
    assert cpu_features.available_cpus() == 1
    monkeypatch.setattr(cpu_features, "_cgroup_cpu_limit", lambda: 0.25)
    assert cpu_features.available_cpus() == 1


@pytest.mark.parametrize(("cores", "inference", "stages"), [(1, 1, 2), (2, 1, 2), (3, 1, 3), (16, 8, 4)])
def test_auto_threads_are_sized_from_the_cores_available(
    cores: int, inference: int, stages: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(settings_module, "available_cpus", lambda: cores)
    auto = ServiceSettings()
    assert (auto.inference_threads, auto.stage_threads) == (inference, stages)
    given = ServiceSettings(torch_threads=5, pipeline_threads=7)
    assert (given.inference_threads, given.stage_threads) == (5, 7)


def test_hardware_bf16_is_read_from_the_cpu_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"avx512f", "avx512_vnni"}))
    assert not cpu_features.has_hardware_bf16()
    monkeypatch.setattr(cpu_features, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
    assert cpu_features.has_hardware_bf16()


def test_default_timeouts_grow_to_fit_a_slow_model_and_explicit_ones_are_kept(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    for name in ("FISHDREAMER_REQUEST_TIMEOUT_S", "FISHDREAMER_STALL_TIMEOUT_S"):
        monkeypatch.delenv(name, raising=False)
    fast, notes = ServiceSettings().fitted_to_batch(0.12)  # the compact model: the defaults stand
    assert (fast.request_timeout_s, fast.stall_timeout_s, notes) == (30.0, 60.0, [])

    slow, notes = ServiceSettings().fitted_to_batch(70.4)  # fishdreamer-s on a CPU: a batch of 2
    assert (slow.request_timeout_s, slow.stall_timeout_s) == (212.0, 352.0)
    assert len(notes) == 2 and "request_timeout_s 30 -> 212 s" in notes[0]

    monkeypatch.setenv("FISHDREAMER_STALL_TIMEOUT_S", "40")  # set by the operator: kept, with a warning
    kept, notes = ServiceSettings(request_timeout_s=500).fitted_to_batch(70.4)
    assert (kept.request_timeout_s, kept.stall_timeout_s) == (500.0, 40.0)
    assert notes == [
        "stall_timeout_s 40 s is shorter than 1.5 warm-up batches (70.4 s each): raise --stall-timeout-s "
        "or every batch will exceed it"
    ]
