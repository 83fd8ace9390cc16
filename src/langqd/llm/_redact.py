"""Keep secrets out of text, and text fit to store: one redaction function, one sanitiser.

:func:`redact` is the one place every error path of the HTTP backends (and the answers
they return) passes through before a message is raised, logged or stored: it replaces the
API key in every form it can take in a message (verbatim, repr/JSON/unicode-escaped,
percent-encoded, base64 as in ``Basic`` auth, the UTF-8 bytes of a non-ASCII key, and the
pieces of a key split at a control character, as a header parser prints a line cut at a
newline) with ``***``. :func:`check_secret` refuses, up front, a key that cannot be sent
in a header at all. :func:`sanitise_text` replaces lone surrogates (which no UTF-8 file can
hold) with U+FFFD.
"""

from __future__ import annotations

import base64
import functools
import json
import re
import urllib.parse

from langqd.errors import ConfigError

__all__ = ["MASK", "check_secret", "redact", "sanitise_text", "secret_forms"]

#: What a secret is replaced with.
MASK = "***"
_MIN_PIECE = 4  # shorter pieces of a split key are not secret on their own (and would mask ordinary text)
_SURROGATE = re.compile(r"[\ud800-\udfff]")


def check_secret(secret: str, env: str) -> None:
    """Refuse a key holding control characters or non-ASCII: :class:`ConfigError` naming ``env``, never the key.

    Such a key cannot go into an HTTP header: a newline would split the header (header
    injection), and a non-ASCII character cannot be encoded; the HTTP library's own error
    would print the key.
    """
    bad = [c for c in secret if not 0x20 <= ord(c) < 0x7F]
    if bad:
        kinds = []
        if any(ord(c) < 0x20 or ord(c) == 0x7F for c in bad):
            kinds.append("control characters (a newline, tab or NUL)")
        if any(ord(c) > 0x7F for c in bad):
            kinds.append("non-ASCII characters")
        raise ConfigError(
            f"the environment variable {env} holds an API key with {' and '.join(kinds)}, which cannot be sent in "
            f"an HTTP header; set {env} to the key alone (printable ASCII, no line breaks)"
        )


def _b64_aligned(data: bytes) -> list[str]:
    """The base64 characters that depend on ``data`` alone, at each of the three alignments in a longer text."""
    out = []
    for offset in range(3):
        encoded = base64.b64encode(b"\0" * offset + data).decode("ascii")
        first = -(-8 * offset // 6)
        last = (8 * (offset + len(data))) // 6
        out.append(encoded[first:last])
    return out


@functools.lru_cache(maxsize=16)
def secret_forms(secret: str) -> tuple[str, ...]:
    """Every form of ``secret`` that :func:`redact` masks, longest first (empty for an empty secret)."""
    if not secret:
        return ()
    forms = {
        secret,
        repr(secret)[1:-1],
        ascii(secret)[1:-1],
        json.dumps(secret)[1:-1],
        json.dumps(secret, ensure_ascii=False)[1:-1],
        secret.encode("unicode_escape").decode("ascii"),
        urllib.parse.quote(secret, safe=""),
        urllib.parse.quote(secret),
        urllib.parse.quote_plus(secret),
    }
    raw = secret.encode("utf-8", "surrogatepass")
    forms.add(repr(raw)[2:-1])
    forms.add(raw.decode("latin-1"))
    forms.add(raw.hex())
    for data in (raw, b":" + raw):
        forms.add(base64.b64encode(data).decode("ascii"))
        forms.add(base64.urlsafe_b64encode(data).decode("ascii"))
    forms.update(part for part in _b64_aligned(raw) if len(part) >= 8)
    pieces = [p for p in re.split(r"[^\x20-\x7e]+", secret) if len(p) >= _MIN_PIECE]
    if len(pieces) > 1 or (pieces and pieces[0] != secret):
        for piece in pieces:
            forms.update({piece, repr(piece)[1:-1], urllib.parse.quote(piece, safe="")})
    return tuple(sorted((f for f in forms if f), key=len, reverse=True))


@functools.lru_cache(maxsize=16)
def _pattern(secret: str) -> re.Pattern[str]:
    return re.compile("|".join(re.escape(f) for f in secret_forms(secret)), re.IGNORECASE)


def redact(text: str, secret: str | None) -> str:
    """``text`` with ``secret`` masked as ``***`` in every form it can take (see the module); ``text`` if no secret."""
    if not secret or not text:
        return text
    lowered = text.lower()  # a fast look first: the regex runs only on text holding some form
    if not any(form.lower() in lowered for form in secret_forms(secret)):
        return text
    return _pattern(secret).sub(MASK, text)


def sanitise_text(text: str) -> tuple[str, bool]:
    """``(text with lone surrogates replaced by U+FFFD, whether any was)``: text any UTF-8 file can hold."""
    if _SURROGATE.search(text) is None:
        return text, False
    return _SURROGATE.sub("\ufffd", text), True
