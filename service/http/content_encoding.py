"""Request bodies sent with ``Content-Encoding`` (RFC 9110 §8.4): gzip and deflate, inflated within the body limit.

tritonclient's ``request_compression_algorithm`` sends ``gzip`` (gzip.compress) or ``deflate`` (zlib.compress, the
zlib format RFC 9110 means by deflate). Inflation stops one byte past the limit, so a small body that inflates to
gigabytes (a "gzip bomb") costs at most ``limit`` bytes before it is refused with 413; any other coding is 415.
"""

from __future__ import annotations

import zlib

from service.core.errors import ErrorCode, ServiceError

ACCEPTED = ("gzip", "deflate")
ACCEPT_ENCODING = ", ".join((*ACCEPTED, "identity"))  # the Accept-Encoding header a 415 answers with (RFC 7694)
_WBITS = {"gzip": 16 + zlib.MAX_WBITS, "deflate": zlib.MAX_WBITS}


def codings(header: str | None) -> list[str]:
    """The codings applied, in the order they were applied; identity (no coding) dropped."""
    listed = [c.strip().lower() for c in (header or "").split(",")]
    return [c for c in listed if c and c != "identity"]


def check_codings(header: str | None) -> list[str]:
    """The codings, or 415 naming those accepted when one is not (before any body is read)."""
    found = codings(header)
    for coding in found:
        if coding not in ACCEPTED:
            raise ServiceError(
                ErrorCode.UNSUPPORTED_MEDIA_TYPE,
                f"Content-Encoding {coding!r} is not accepted; send the body as gzip, deflate or unencoded",
            )
    return found


def inflate(body: bytes, header: str | None, limit: int) -> bytes:
    """``body`` with every coding of ``header`` undone (last applied first); 413 once it passes ``limit`` bytes."""
    for coding in reversed(check_codings(header)):
        body = _inflate_one(body, coding, limit)
    return body


CHUNK = 1 << 20  # inflate 1 MiB at a time: a refused bomb holds at most limit + 1 MiB
MAX_GZIP_MEMBERS = 16  # concatenated gzip files; tritonclient and HTTP clients send one


def _inflate_one(data: bytes, coding: str, limit: int) -> bytes:
    pieces: list[bytes] = []
    size, members = 0, 1
    inflater = zlib.decompressobj(_WBITS[coding])
    while True:
        try:
            piece = inflater.decompress(data, CHUNK)
        except zlib.error as exc:
            raise ServiceError(ErrorCode.BAD_REQUEST, f"the {coding} body does not inflate: {exc}") from None
        pieces.append(piece)
        size += len(piece)
        if size > limit:
            raise ServiceError(
                ErrorCode.BODY_TOO_LARGE, f"the {coding} body inflates to over {limit} bytes (the limit)"
            )
        if inflater.eof:  # checked first: at the end, what follows shows in unconsumed_tail too
            if inflater.unused_data and coding == "gzip":  # gzip allows several members one after another
                members += 1
                if members > MAX_GZIP_MEMBERS:  # each starts with a copy of all after it: many would cost n²
                    raise ServiceError(
                        ErrorCode.BAD_REQUEST,
                        f"the gzip body has over {MAX_GZIP_MEMBERS} members; compress the body as one stream",
                    )
                data, inflater = inflater.unused_data, zlib.decompressobj(_WBITS[coding])
                continue
            if inflater.unused_data:
                trailing = len(inflater.unused_data)
                raise ServiceError(ErrorCode.BAD_REQUEST, f"{trailing} bytes follow the {coding} stream")
            return b"".join(pieces)
        if not inflater.unconsumed_tail and len(piece) < CHUNK:  # all input read, no output pending, no end
            raise ServiceError(ErrorCode.BAD_REQUEST, f"the {coding} body is truncated")
        data = inflater.unconsumed_tail
