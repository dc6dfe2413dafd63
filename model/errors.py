"""Errors that cross the model package's boundary, each with a message that says what to fix."""


class FishDreamerError(Exception):
    """Base class: a failure the caller can act on (bad input, bad file), never a bug."""


class ImageError(FishDreamerError, ValueError):
    """The image cannot be used: undecodable, too small, too large, unsupported mode."""


class ImageTooLargeError(ImageError):
    """The image's header claims more pixels (or a longer side) than the limit: refused before decoding."""


class FovError(FishDreamerError, ValueError):
    """The field-of-view circle is invalid for this image."""


class FovNotFoundError(FovError):
    """No FoV border was found (a plain photo, a blank frame) and the caller asked for frames with one."""


class WeightsError(FishDreamerError):
    """A weights file is missing, truncated or incompatible with the model."""


class CheckpointError(WeightsError):
    """The authors' checkpoint is unreadable, unsafe or does not match the manifest."""
