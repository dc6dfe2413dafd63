"""Fisheye beyond-FoV data: the paper's pinhole→fisheye derivation, the SynthStreet generator,
source-dataset layouts, the derived-set writer and the torch Dataset that reads it.

Derived-set layout (the training helper and the evaluator depend on it)::

    OUT/<split>/<city>/<stem>_leftImg8bit.png         complete fisheye RGB
    OUT/<split>/<city>/<stem>_gtFine_labelTrainIds.png uint8 trainIds, 255 = void
    OUT/<split>/<city>/<stem>_mask.png                uint8, 255 = blind (outside the FoV circle)
    OUT/manifest.json
"""

IMAGE_SUFFIX = "_leftImg8bit.png"
LABEL_SUFFIX = "_gtFine_labelTrainIds.png"
MASK_SUFFIX = "_mask.png"
MANIFEST_NAME = "manifest.json"

from model.errors import FishDreamerError  # noqa: E402


class DatasetError(FishDreamerError, ValueError):
    """A source or derived dataset is missing, malformed or inconsistent; the message says which file."""
