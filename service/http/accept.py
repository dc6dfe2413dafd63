"""``Accept`` negotiation for POST /complete: JSON (the default) or the completed image's bytes alone.

The media ranges and their q-values are weighed as RFC 9110 §12.5.1 says: each offered type takes the q of
the most specific range that matches it (``image/png`` over ``image/*`` over ``*/*``), q = 0 means "not
acceptable", and the highest q wins. On a tie the more specific match wins, then the one named first;
an image matched by ``*/*`` alone never beats JSON. A header naming image types only, none of which we
produce, is refused; one naming neither (``text/html``) gets JSON.
"""

from __future__ import annotations

import math

JSON = "application/json"
IMAGE_TYPES = {"image/png": "png", "image/jpeg": "jpeg", "image/webp": "webp"}


class NotAcceptable(ValueError):
    """An Accept header that rules out everything this endpoint answers with."""


def media_ranges(header: str) -> list[tuple[str, float]]:
    """``Accept`` → [(lower-case range, q)] in header order; a malformed q counts as 1, as most servers read it."""
    ranges = []
    for part in header.split(","):
        name, *params = (piece.strip() for piece in part.split(";"))
        if not name:
            continue
        q = 1.0
        for param in params:
            key, _, value = param.partition("=")
            if key.strip().lower() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 1.0
                q = min(max(q, 0.0), 1.0) if math.isfinite(q) else 1.0  # q=nan would compare false to all
        ranges.append((name.lower(), q))
    return ranges


def _quality(media_type: str, ranges: list[tuple[str, float]]) -> tuple[float, int, int]:
    """(q, specificity 0-3, header position) of ``media_type`` under ``ranges``; q 0 where none matches."""
    major = media_type.split("/")[0]
    best = (0.0, 0, len(ranges))
    for position, (name, q) in enumerate(ranges):
        specificity = 3 if name == media_type else 2 if name == f"{major}/*" else 1 if name == "*/*" else 0
        if specificity > best[1]:
            best = (q, specificity, position)
    return best


def negotiated_image_format(header: str | None) -> str | None:
    """The completed-image format the header prefers to JSON (png, jpeg or webp), None for JSON.

    Raises ``NotAcceptable`` when the header rules out JSON and every image type we produce."""
    if not header or not header.strip():
        return None
    ranges = media_ranges(header)
    json_q, json_specificity, json_position = _quality(JSON, ranges)
    images = sorted(
        ((*_quality(media_type, ranges), fmt) for media_type, fmt in IMAGE_TYPES.items()),
        key=lambda item: (-item[0], -item[1], item[2]),
    )
    image_q, image_specificity, image_position, image_format = images[0]
    if image_q == 0.0 and json_q == 0.0:
        if json_specificity or any(name.startswith("image/") for name, _ in ranges):  # JSON or images refused
            raise NotAcceptable(header)
        return None  # e.g. text/html only: JSON, as an API without negotiation would answer
    if image_q != json_q:
        return image_format if image_q > json_q else None
    if image_specificity < 2 or image_specificity < json_specificity:
        return None
    return image_format if image_specificity > json_specificity or image_position < json_position else None
