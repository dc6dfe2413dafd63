"""An endless, seeded shuffle that can start at any batch, so a resumed run sees the same batches."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler

from model.train.config import TrainConfigError


class ResumableShuffleSampler(Sampler[int]):
    """Yields sample indices forever, epoch after epoch, each epoch a permutation seeded by (seed, epoch).

    Every epoch holds ``batches_per_epoch`` full batches (the remainder of the permutation is
    dropped, as ``drop_last`` would). ``start_batch`` is the number of batches already consumed:
    the sampler's whole state, because the trainer counts the batches it has actually trained on
    (not those a prefetching DataLoader has read ahead).
    """

    def __init__(self, num_samples: int, batch_size: int, seed: int, start_batch: int = 0) -> None:
        if num_samples < batch_size:
            raise TrainConfigError(
                f"the training split has {num_samples} samples, fewer than optim.batch_size={batch_size}"
            )
        self.num_samples = num_samples
        self.batch_size = batch_size
        self.seed = seed
        self.start_batch = start_batch
        self.batches_per_epoch = num_samples // batch_size

    def position(self, batches_consumed: int) -> dict[str, int]:
        """Where ``batches_consumed`` batches leave the shuffle: epoch and batch within it."""
        epoch, batch = divmod(batches_consumed, self.batches_per_epoch)
        return {"epoch": epoch, "batch_in_epoch": batch, "batches_consumed": batches_consumed}

    def permutation(self, epoch: int) -> torch.Tensor:
        generator = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
        return torch.randperm(self.num_samples, generator=generator)

    def __iter__(self) -> Iterator[int]:
        epoch, batch = divmod(self.start_batch, self.batches_per_epoch)
        used = self.batches_per_epoch * self.batch_size
        while True:
            yield from self.permutation(epoch)[batch * self.batch_size : used].tolist()
            epoch, batch = epoch + 1, 0

    def __len__(self) -> int:  # DataLoader asks; the stream is endless, the trainer stops it
        return 2**62
