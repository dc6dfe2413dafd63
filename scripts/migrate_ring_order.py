"""Re-lay out weights trained before the polar ring order was fixed (inner disc first) for the release's
order (outermost first), so the model computes the same outputs; records the change in config.json.

    .venv/bin/python scripts/migrate_ring_order.py model/weights/default

Only the PCA token embeddings read the masks' channel layout (model.pca.reorder_pca_masks). Weights whose
provenance already records ``polar_ring_order`` are refused, so running it twice cannot undo it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from safetensors.torch import save_file

from model.pca import reorder_pca_masks
from model.weights import (
    CONFIG_FILE,
    FORMAT_NAME,
    TENSORS_FILE,
    file_sha256,
    load_weights,
    read_weights_info,
    state_sha256,
)

RING_ORDER = "outermost first (outside, outer ring, ..., inner disc), as the release"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("weights", type=Path)
    args = parser.parse_args()

    info = read_weights_info(args.weights, verify_hash=True)
    if "polar_ring_order" in info.provenance:
        print(f"{info.path} already uses {info.provenance['polar_ring_order']['order']}; nothing to do")
        return 1
    pca = info.config.pca
    old_order = list(range(pca.num_masks))[::-1]  # new slot k holds the mask that sat in old slot M-1-k
    model, _ = load_weights(info.path)
    previous_state = state_sha256(model.state_dict())  # a file sha256 also depends on its layout
    state = reorder_pca_masks(model.state_dict(), pca.num_masks, info.config.head_channels, pca.patch_size, old_order)
    tensors = info.path / TENSORS_FILE
    previous_sha = file_sha256(tensors)
    save_file(state, str(tensors), metadata={"format": FORMAT_NAME, "variant": info.config.name})

    meta = json.loads((info.path / CONFIG_FILE).read_text())
    meta["sha256"] = file_sha256(tensors)
    meta["provenance"]["polar_ring_order"] = {
        "order": RING_ORDER,
        "migrated_from_sha256": previous_sha,
        "migrated_from_state_sha256": previous_state,
        "how": "trained with the inner disc first; PCA to_patch_embedding LayerNorm/Linear permuted "
        "(scripts/migrate_ring_order.py), outputs unchanged (tests/test_ring_order.py)",
    }
    (info.path / CONFIG_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    print(f"re-laid out {info.path}: sha256 {previous_sha[:12]}… -> {meta['sha256'][:12]}…")
    return 0


if __name__ == "__main__":
    sys.exit(main())
