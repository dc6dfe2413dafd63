"""Write SynthStreet scenes in the official Cityscapes layout, so ``derive`` treats them like Cityscapes.

    OUT/leftImg8bit/<split>/synthstreet/<stem>_leftImg8bit.png
    OUT/gtFine/<split>/synthstreet/<stem>_gtFine_labelIds.png       (Cityscapes labelIds)
    OUT/gtFine/<split>/synthstreet/<stem>_gtFine_labelTrainIds.png  (trainIds)

Sample ``k`` of a run with base seed ``S`` is rendered from seed ``S + k`` and named
``synthstreet_<S + k:08d>``. Finished samples are skipped, so an interrupted run resumes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
from cityscapesscripts.helpers.labels import labels as cityscapes_labels

from model.data import DatasetError
from model.data.derive import DeriveJob, check_previous_parameters, derive_arrays, existing_record, write_manifest
from model.data.distortion import FisheyeDistortion
from model.data.layouts import SourcePair
from model.data.lens import LensVariation
from model.data.parallel import run_parallel
from model.data.pngio import encode_png, write_atomic
from model.data.synthstreet import DEFAULT_HEIGHT, DEFAULT_WIDTH, DomainRandomisation, render
from model.labels import NUM_CLASSES

CITY = "synthstreet"
GENERATOR_VERSION = 1  # bump when the renderer changes what a seed produces


def _train_id_to_label_id() -> np.ndarray:
    lut = np.zeros(256, dtype=np.uint8)  # void → labelId 0 "unlabeled"
    for lab in cityscapes_labels:
        if 0 <= lab.trainId < NUM_CLASSES and lab.id >= 0:
            lut[lab.trainId] = lab.id
    return lut


TRAINID_TO_LABELID = _train_id_to_label_id()


@dataclass(frozen=True)
class SynthJob:
    out: Path
    split: str
    width: int
    height: int


def sample_stem(seed: int) -> str:
    return f"{CITY}_{seed:08d}"


def sample_paths(out: Path, split: str, seed: int) -> dict[str, Path]:
    stem = sample_stem(seed)
    image_dir = out / "leftImg8bit" / split / CITY
    label_dir = out / "gtFine" / split / CITY
    return {
        "image": image_dir / f"{stem}_leftImg8bit.png",
        "label_ids": label_dir / f"{stem}_gtFine_labelIds.png",
        "train_ids": label_dir / f"{stem}_gtFine_labelTrainIds.png",
    }


def _write_sample(job: SynthJob, seed: int) -> bool:
    """Render and write one scene; False when it was already there."""
    paths = sample_paths(job.out, job.split, seed)
    if all(p.exists() for p in paths.values()):
        return False
    image, train_ids = render(seed, job.width, job.height)
    write_atomic(paths["label_ids"], encode_png(TRAINID_TO_LABELID[train_ids]))
    write_atomic(paths["train_ids"], encode_png(train_ids))
    write_atomic(paths["image"], encode_png(image, rgb=True))  # last: its presence marks the sample done
    return True


def _check_arguments(count: int, seed: int, split: str, width: int, height: int) -> None:
    if count < 1:
        raise DatasetError(f"count must be at least 1, got {count}")
    if seed < 0:
        raise DatasetError(f"seed must be non-negative, got {seed}")
    if width < 64 or height < 64:
        raise DatasetError(f"scenes of {width}×{height} px are too small; use at least 64×64")
    if not split or "/" in split or split.startswith("."):
        raise DatasetError(f"split name {split!r} is not a plain folder name")


def synthesize(
    out: Path,
    count: int,
    seed: int,
    split: str = "train",
    workers: int = 1,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    progress: bool = True,
) -> dict[str, object]:
    """Generate ``count`` scenes from seeds ``seed .. seed + count - 1``; returns the run record."""
    _check_arguments(count, seed, split, width, height)
    job = SynthJob(Path(out), split, width, height)
    seeds = list(range(seed, seed + count))
    written = sum(run_parallel(partial(_write_sample, job), seeds, workers, f"synth {split}", progress))
    record = {
        "generator": "synthstreet",
        "generator_version": GENERATOR_VERSION,
        "split": split,
        "seed": seed,
        "count": count,
        "width": width,
        "height": height,
        "written": written,
        "skipped": count - written,
    }
    runs_file = Path(out) / f"synthstreet_{split}.json"
    runs_file.write_text(json.dumps({k: v for k, v in record.items() if k not in ("written", "skipped")}, indent=2))
    return record


@dataclass(frozen=True)
class SynthDeriveJob:
    derive: DeriveJob
    width: int
    height: int
    randomisation: DomainRandomisation | None = None


def _source_pair(source_root: Path, split: str, seed: int) -> SourcePair:
    """The pair the two-step path (synth to ``source_root``, then derive) would read for this seed."""
    paths = sample_paths(source_root, split, seed)
    return SourcePair(paths["image"], paths["label_ids"], "labelIds", split, CITY, sample_stem(seed))


def _synth_derive_one(job: SynthDeriveJob, item: tuple[str, int]) -> dict[str, object]:
    split, seed = item
    pair = _source_pair(job.derive.source_root, split, seed)
    done = existing_record(job.derive, pair)
    if done is not None:
        return done
    image, train_ids = render(seed, job.width, job.height, job.randomisation)
    return derive_arrays(job.derive, pair, image, train_ids)


def source_record(
    source_root: Path, runs: list[tuple[str, int, int]], width: int, height: int,
    randomisation: DomainRandomisation | None = None,
) -> dict[str, object]:  # fmt: skip
    """How a SynthStreet-BF manifest describes its source: the generator, its version and the seeds."""
    record: dict[str, object] = {
        "path": source_root.name,  # relative to the derived set, so equal runs give equal manifests
        "layout": "cityscapes",
        "generator": "synthstreet",
        "generator_version": GENERATOR_VERSION,
        "width": width,
        "height": height,
        "runs": [{"split": split, "count": count, "seed": seed} for split, count, seed in runs],
    }
    if randomisation is not None:
        record["randomisation"] = randomisation.as_dict()
    return record


def synthesize_derived(
    out: Path,
    runs: list[tuple[str, int, int]],
    distortion: FisheyeDistortion,
    workers: int = 1,
    width: int = DEFAULT_WIDTH,
    height: int = DEFAULT_HEIGHT,
    progress: bool = True,
    randomisation: DomainRandomisation | None = None,
    lens: LensVariation | None = None,
) -> dict[str, object]:
    """Render and derive in one pass, without writing the perspective scenes.

    ``runs`` lists ``(split, count, base_seed)``. The derived files are byte-identical to running
    ``synthesize`` into ``out/source`` and then ``derive`` (PNG is lossless and labelIds map back to
    the same trainIds), and so is the manifest. ``randomisation`` (textures, photometry) and ``lens``
    (per-sample geometry) make the domain-randomised variant; without them the output is unchanged.
    """
    out = Path(out)
    for split, count, seed in runs:
        _check_arguments(count, seed, split, width, height)
    check_previous_parameters(out, distortion, lens)
    source_root = out / "source"
    derive_job = DeriveJob(out, source_root, distortion, lens, (width, height))
    job = SynthDeriveJob(derive_job, width, height, randomisation)
    items = [(split, seed + k) for split, count, seed in runs for k in range(count)]
    records = list(run_parallel(partial(_synth_derive_one, job), items, workers, "synthstreet-bf", progress))
    source = source_record(source_root, runs, width, height, randomisation)
    return write_manifest(records, source, distortion, out, lens)
