"""A WordPiece tokenizer trained on the trajectory descriptions (SPEC section 6, about 1500 tokens).

:class:`TextTokenizer` wraps a Hugging Face ``tokenizers`` WordPiece model
(the vocabulary itself is learned deterministically by :meth:`TextTokenizer.fit`:
characters, then whole words by count; the ``tokenizers`` trainer gave a different
vocabulary in every process), with BERT-like text handling: Unicode NFD, lowercasing and
accent stripping, then a split on whitespace and punctuation. The describer's
``<DESCRIPTOR>`` placeholder is one special token, so a request "go to <DESCRIPTOR>" asks
the model for a behaviour descriptor instead of a place name (it is never split into
``<``, ``descriptor``, ``>``).

Every encoding is ``[CLS] text tokens [SEP]`` (ids 2 and 3) at most ``max_length`` tokens
long; ``[PAD]`` is id 0 so padded batches are zero-filled. Over-long texts are never cut
silently: ``overflow="error"`` raises, ``overflow="truncate"`` cuts, counts the cut texts in
``n_truncated_`` and logs a warning through :mod:`logging`.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
from tokenizers import AddedToken, Tokenizer, decoders, models, normalizers, pre_tokenizers

from langqd import __version__
from langqd._core._io import atomic_write_json, read_versioned_json
from langqd._core._validate import check_int
from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm.offline import DESCRIPTOR

__all__ = ["TOKENIZER_FORMAT", "TOKENIZER_VERSION", "TextTokenizer"]

logger = logging.getLogger(__name__)

#: Format name and version of the JSON file :meth:`TextTokenizer.save` writes.
TOKENIZER_FORMAT = "langqd.tokenizer"
TOKENIZER_VERSION = 1

Overflow = Literal["error", "truncate"]

PAD, UNK, CLS, SEP = "[PAD]", "[UNK]", "[CLS]", "[SEP]"
# In id order: [PAD]=0, [UNK]=1, [CLS]=2, [SEP]=3, <DESCRIPTOR>=4.
_SPECIALS = (PAD, UNK, CLS, SEP, DESCRIPTOR)
_WORDPIECE_PREFIX = "##"


class TextTokenizer:
    """WordPiece tokenizer of the descriptions: ``fit(texts)``, then ``encode`` / ``decode`` / ``save``.

    Settings (the constructor only stores and checks them, ``fit`` does the work):

    * ``vocab_size``: the largest vocabulary :meth:`fit` may build (1500 as in the paper);
      the learned size, often smaller on a small corpus, is :attr:`vocab_size_`;
    * ``min_frequency``: how often a piece must occur to become a token;
    * ``lowercase`` / ``strip_accents``: the normaliser (after Unicode NFD), so "Café" and
      "cafe" are one token;
    * ``max_length``: the longest encoding, ``[CLS]`` and ``[SEP]`` included (226, the
      text part of the model's context);
    * ``overflow``: what a longer text does: ``"error"`` raises :class:`InputError`,
      ``"truncate"`` keeps the first ``max_length - 2`` text tokens, increments
      :attr:`n_truncated_` and logs a warning.

    Special tokens, in id order: ``[PAD]`` (0), ``[UNK]`` (1, pieces never seen in
    training), ``[CLS]`` (2, starts every encoding), ``[SEP]`` (3, ends it) and the
    describer's ``<DESCRIPTOR>`` (4), matched case-sensitively before normalisation.
    """

    def __init__(
        self,
        vocab_size: int = 1500,
        min_frequency: int = 2,
        lowercase: bool = True,
        strip_accents: bool = True,
        max_length: int = 226,
        overflow: Overflow = "error",
    ) -> None:
        self.vocab_size = check_int(vocab_size, "vocab_size", minimum=len(_SPECIALS) + 1, numpy=True)
        self.min_frequency = check_int(min_frequency, "min_frequency", minimum=1, numpy=True)
        self.max_length = check_int(max_length, "max_length", minimum=3, numpy=True)
        if not isinstance(lowercase, bool) or not isinstance(strip_accents, bool):
            raise ConfigError(f"lowercase and strip_accents must be bools, got {lowercase!r} and {strip_accents!r}")
        self.lowercase = lowercase
        self.strip_accents = strip_accents
        if overflow not in ("error", "truncate"):
            raise ConfigError(f"overflow must be 'error' or 'truncate', got {overflow!r}")
        self.overflow: Overflow = overflow
        #: Texts cut to ``max_length`` so far (only with ``overflow="truncate"``).
        self.n_truncated_ = 0
        self._tokenizer: Tokenizer | None = None

    # -- settings -----------------------------------------------------------------------------
    def _settings(self) -> dict[str, Any]:
        return {
            "vocab_size": self.vocab_size,
            "min_frequency": self.min_frequency,
            "lowercase": self.lowercase,
            "strip_accents": self.strip_accents,
            "max_length": self.max_length,
            "overflow": self.overflow,
        }

    def _new_tokenizer(self, vocab: dict[str, int] | None = None) -> Tokenizer:
        tok = Tokenizer(models.WordPiece(vocab=vocab, unk_token=UNK, continuing_subword_prefix=_WORDPIECE_PREFIX))
        steps: list[normalizers.Normalizer] = [normalizers.NFD()]
        if self.lowercase:
            steps.append(normalizers.Lowercase())
        if self.strip_accents:
            steps.append(normalizers.StripAccents())
        tok.normalizer = normalizers.Sequence(steps)
        tok.pre_tokenizer = pre_tokenizers.BertPreTokenizer()
        tok.decoder = decoders.WordPiece(prefix=_WORDPIECE_PREFIX, cleanup=True)
        return tok

    def _learn_vocabulary(self, corpus: Sequence[str]) -> dict[str, int]:
        """Token -> id, deterministic for a given corpus and settings (see :meth:`fit`)."""
        probe = self._new_tokenizer(vocab={UNK: 0})
        assert probe.normalizer is not None and probe.pre_tokenizer is not None
        counts: dict[str, int] = {}
        for text in corpus:
            normal = probe.normalizer.normalize_str(text.replace(DESCRIPTOR, " "))
            for word, _ in probe.pre_tokenizer.pre_tokenize_str(normal):
                counts[word] = counts.get(word, 0) + 1
        initial = sorted({w[0] for w in counts})
        continuation = sorted({_WORDPIECE_PREFIX + c for w in counts for c in w[1:]})
        tokens = [*_SPECIALS, *initial, *continuation]
        if len(tokens) > self.vocab_size:
            raise ConfigError(
                f"vocab_size={self.vocab_size} cannot hold the {len(tokens)} special and character tokens "
                f"this corpus needs; use vocab_size >= {len(tokens)}"
            )
        seen = set(tokens)
        words = sorted((w for w, c in counts.items() if c >= self.min_frequency), key=lambda w: (-counts[w], w))
        for word in words:
            if len(tokens) >= self.vocab_size:
                break
            if word not in seen:
                tokens.append(word)
                seen.add(word)
        return {token: i for i, token in enumerate(tokens)}

    # -- training -----------------------------------------------------------------------------
    def fit(self, texts: Iterable[str]) -> TextTokenizer:
        """Train the WordPiece vocabulary on ``texts`` (e.g. the training descriptions); return self.

        Raises :class:`InputError` for a non-string item or a corpus with no non-blank text.
        Refitting replaces the vocabulary and resets :attr:`n_truncated_`.
        """
        if isinstance(texts, str):
            raise InputError("fit takes an iterable of texts, not one str; wrap it in a list")
        corpus = list(texts)
        for i, text in enumerate(corpus):
            if not isinstance(text, str):
                raise InputError(f"fit: text {i} is a {type(text).__name__}, expected str")
        if not any(t.strip() for t in corpus):
            raise InputError("fit needs at least one non-blank text; pass the descriptions' texts")
        # Our own deterministic vocabulary learner: the tokenizers WordPiece trainer breaks
        # frequency ties in a per-process hash order, so the same corpus gave a different
        # vocabulary in every new process. Here: the special tokens, every character seen
        # (word-initial and "##" continuation forms, so any word can be spelled), then whole
        # words by descending count (ties alphabetical) while they fit in ``vocab_size``.
        # Encoding stays WordPiece's greedy longest match, run by tokenizers.
        tok = self._new_tokenizer(vocab=self._learn_vocabulary(corpus))
        tok.add_special_tokens([AddedToken(sp, normalized=False, special=True) for sp in _SPECIALS])
        for i, special in enumerate(_SPECIALS):
            if tok.token_to_id(special) != i:  # pragma: no cover - guards a tokenizers behaviour change
                raise FormatError(f"the trained vocabulary put {special} at {tok.token_to_id(special)}, expected {i}")
        self._tokenizer = tok
        self.n_truncated_ = 0
        return self

    @property
    def fitted(self) -> bool:
        """Whether a vocabulary exists (after :meth:`fit` or :meth:`load`)."""
        return self._tokenizer is not None

    def _tok(self) -> Tokenizer:
        if self._tokenizer is None:
            raise InputError("this TextTokenizer is not fitted: call fit(texts) or TextTokenizer.load(path) first")
        return self._tokenizer

    # -- vocabulary ---------------------------------------------------------------------------
    @property
    def vocab_size_(self) -> int:
        """The learned vocabulary size, special tokens included (the embedding table's rows)."""
        return int(self._tok().get_vocab_size())

    @property
    def pad_id(self) -> int:
        """Id of ``[PAD]`` (0): the value of padded positions in :meth:`encode_batch`."""
        return 0

    @property
    def unk_id(self) -> int:
        """Id of ``[UNK]`` (1): pieces not in the vocabulary."""
        return 1

    @property
    def cls_id(self) -> int:
        """Id of ``[CLS]`` (2): the first token of every encoding."""
        return 2

    @property
    def sep_id(self) -> int:
        """Id of ``[SEP]`` (3): the last token of every encoding."""
        return 3

    @property
    def descriptor_id(self) -> int:
        """Id of ``<DESCRIPTOR>`` (4): the placeholder for a target behaviour descriptor."""
        return 4

    def vocabulary(self) -> dict[str, int]:
        """Token -> id of the whole vocabulary (word-continuation pieces start with ``##``)."""
        return dict(self._tok().get_vocab(with_added_tokens=True))

    def normalize(self, text: str) -> str:
        """``text`` as the tokenizer sees it: NFD, then lowercased and accent-stripped per the settings."""
        tok = self._tok()
        assert tok.normalizer is not None
        return str(tok.normalizer.normalize_str(text))

    # -- encoding -----------------------------------------------------------------------------
    def _encode_one(self, text: str, where: str) -> tuple[np.ndarray, bool]:
        if not isinstance(text, str):
            raise InputError(f"{where} must be a str, got {type(text).__name__}")
        ids = self._tok().encode(text, add_special_tokens=False).ids
        limit = self.max_length - 2
        truncated = len(ids) > limit
        if truncated:
            if self.overflow == "error":
                raise InputError(
                    f"{where} encodes to {len(ids) + 2} tokens ([CLS] and [SEP] included) but max_length is "
                    f"{self.max_length}; shorten the text, raise max_length or use overflow='truncate'"
                )
            ids = ids[:limit]
        out = np.empty(len(ids) + 2, dtype=np.int64)
        out[0], out[-1] = self.cls_id, self.sep_id
        out[1:-1] = ids
        return out, truncated

    def encode(self, text: str) -> npt.NDArray[np.int64]:
        """The (L,) int64 ids of ``[CLS] text [SEP]``, L <= ``max_length`` (see ``overflow``)."""
        ids, truncated = self._encode_one(text, "text")
        if truncated:
            self.n_truncated_ += 1
            logger.warning("a text was truncated to max_length=%d tokens", self.max_length)
        return ids

    def encode_batch(
        self, texts: Sequence[str], *, pad_to: int | None = None
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
        """Encode and right-pad ``texts``: (B, L) int64 ids and a (B, L) bool mask, True on real tokens.

        L is the longest encoding, or ``pad_to`` (which must then be at least that long).
        """
        if isinstance(texts, str):
            raise InputError("encode_batch takes a sequence of texts, not one str; use encode(text)")
        encoded: list[np.ndarray] = []
        cut = 0
        for i, text in enumerate(texts):
            ids, truncated = self._encode_one(text, f"text {i}")
            encoded.append(ids)
            cut += truncated
        if cut:
            self.n_truncated_ += cut
            logger.warning("%d of %d texts were truncated to max_length=%d tokens", cut, len(encoded), self.max_length)
        longest = max((e.size for e in encoded), default=0)
        if pad_to is None:
            width = longest
        else:
            width = check_int(pad_to, "pad_to", minimum=0, numpy=True)
            if width < longest:
                raise InputError(f"pad_to={width} is shorter than the longest encoding ({longest} tokens); raise it")
        ids_out = np.full((len(encoded), width), self.pad_id, dtype=np.int64)
        mask = np.zeros((len(encoded), width), dtype=np.bool_)
        for row, ids in enumerate(encoded):
            ids_out[row, : ids.size] = ids
            mask[row, : ids.size] = True
        return ids_out, mask

    def decode(self, ids: Sequence[int] | np.ndarray) -> str:
        """The text of ``ids`` (normalised: lowercase, no accents); ``[PAD]``, ``[CLS]``, ``[SEP]`` are dropped.

        ``<DESCRIPTOR>`` and ``[UNK]`` stay in the text. Raises :class:`InputError` for ids
        outside the vocabulary.
        """
        arr = np.asarray(ids)
        if arr.size and (arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer)):
            raise InputError(f"decode takes a 1-d sequence of int ids, got dtype {arr.dtype} shape {arr.shape}")
        tok = self._tok()
        size = tok.get_vocab_size()
        if arr.size and (arr.min() < 0 or arr.max() >= size):
            raise InputError(f"ids must lie in [0, {size}) for this vocabulary, got {int(arr.min())}..{int(arr.max())}")
        keep = [int(i) for i in arr.reshape(-1) if int(i) not in (self.pad_id, self.cls_id, self.sep_id)]
        return str(tok.decode(keep, skip_special_tokens=False))

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the tokenizer as one JSON file (atomically): header, settings and the ``tokenizers`` JSON."""
        document = {
            "format": TOKENIZER_FORMAT,
            "version": TOKENIZER_VERSION,
            "langqd_version": __version__,
            "settings": self._settings(),
            "tokenizer": json.loads(self._tok().to_str()),
        }
        return atomic_write_json(path, document)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TextTokenizer:
        """Read a tokenizer written by :meth:`save`; a foreign, truncated or newer file raises :class:`FormatError`."""
        source = Path(path)
        document = read_versioned_json(
            source, kind=TOKENIZER_FORMAT, versions=(TOKENIZER_VERSION,), what="tokenizer file"
        )
        settings, inner = document.get("settings"), document.get("tokenizer")
        if not isinstance(settings, dict) or not isinstance(inner, dict):
            raise FormatError(f"{source} lacks the 'settings' or 'tokenizer' object; re-save the tokenizer")
        try:
            out = cls(**settings)
            tok = Tokenizer.from_str(json.dumps(inner))
        except Exception as exc:  # tokenizers raises plain Exception for a bad document
            raise FormatError(f"{source} holds an invalid tokenizer: {exc}; re-save it") from exc
        for i, special in enumerate(_SPECIALS):
            if tok.token_to_id(special) != i:
                raise FormatError(f"{source}: {special} has id {tok.token_to_id(special)}, expected {i}; re-fit")
        out._tokenizer = tok
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, TextTokenizer):
            return NotImplemented
        mine = None if self._tokenizer is None else self._tokenizer.to_str()
        theirs = None if other._tokenizer is None else other._tokenizer.to_str()
        return self._settings() == other._settings() and mine == theirs

    __hash__ = None  # type: ignore[assignment]  # mutable (fit), so unhashable

    def __repr__(self) -> str:
        learned = f", vocab_size_={self.vocab_size_}" if self.fitted else ", unfitted"
        return f"TextTokenizer(vocab_size={self.vocab_size}, max_length={self.max_length}{learned})"
