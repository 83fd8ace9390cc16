from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langqd.errors import ConfigError, FormatError, InputError
from langqd.llm.offline import DESCRIPTOR
from langqd.model import TextTokenizer

CORPUS = [
    "Go to the fridge, then to the sofa.",
    "Please reach the <DESCRIPTOR> after passing the red tile.",
    "The robot drives north of the bed and stops near the Café table.",
    "Drive past the statue, the chair and the stove to <DESCRIPTOR>.",
    "Go to the green tile, then the blue tile, then the bathtub.",
    "The robot wanders near the cabinet before reaching the fan.",
] * 3
WORDS = sorted({w.strip(".,") for t in CORPUS for w in t.split() if w.strip(".,").isalpha()})
SHARED = TextTokenizer(vocab_size=300).fit(CORPUS)
VOCAB_WORDS = sorted(w for w in SHARED.vocabulary() if w.isalpha())  # whole-word tokens, no ## pieces


@pytest.fixture(scope="module")
def tokenizer() -> TextTokenizer:
    return TextTokenizer(vocab_size=300).fit(CORPUS)


def test_constructor_does_no_work_and_checks_settings() -> None:
    tok = TextTokenizer()
    assert not tok.fitted
    with pytest.raises(InputError, match="not fitted"):
        tok.encode("go")
    with pytest.raises(InputError, match="not fitted"):
        _ = tok.vocab_size_
    with pytest.raises(ConfigError, match="overflow"):
        TextTokenizer(overflow="drop")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="max_length"):
        TextTokenizer(max_length=2)


def test_fit_on_empty_corpus_is_a_clear_error() -> None:
    with pytest.raises(InputError, match="non-blank"):
        TextTokenizer().fit([])
    with pytest.raises(InputError, match="non-blank"):
        TextTokenizer().fit(["  ", ""])
    with pytest.raises(InputError, match="not one str"):
        TextTokenizer().fit("go to the sofa")


def test_special_ids_and_descriptor_is_one_token(tokenizer: TextTokenizer) -> None:
    vocab = tokenizer.vocabulary()
    assert [vocab[s] for s in ("[PAD]", "[UNK]", "[CLS]", "[SEP]", DESCRIPTOR)] == [0, 1, 2, 3, 4]
    assert tokenizer.pad_id == 0 and tokenizer.descriptor_id == 4
    ids = tokenizer.encode(f"go to {DESCRIPTOR}.")
    assert ids.dtype == np.int64 and ids[0] == tokenizer.cls_id and ids[-1] == tokenizer.sep_id
    assert (ids == tokenizer.descriptor_id).sum() == 1
    assert len(ids) == 2 + 4  # go, to, <DESCRIPTOR>, "."
    assert tokenizer.decode(ids) == f"go to {DESCRIPTOR}."
    assert 5 < tokenizer.vocab_size_ <= 300


def test_round_trip_on_lowercase_text_and_normalisation(tokenizer: TextTokenizer) -> None:
    text = "go to the fridge, then to the sofa."
    assert tokenizer.decode(tokenizer.encode(text)) == text
    assert tokenizer.decode(tokenizer.encode("Stops near the CAFÉ")) == "stops near the cafe"
    assert tokenizer.unk_id in tokenizer.encode("zzqx")  # never-seen characters


def test_encode_batch_pads_and_masks(tokenizer: TextTokenizer) -> None:
    ids, mask = tokenizer.encode_batch(["go", "go to the sofa"])
    assert ids.shape == mask.shape == (2, 6) and ids.dtype == np.int64 and mask.dtype == np.bool_
    assert mask.sum(axis=1).tolist() == [3, 6]
    assert (ids[~mask] == tokenizer.pad_id).all()
    np.testing.assert_array_equal(ids[1], tokenizer.encode("go to the sofa"))
    wide, wide_mask = tokenizer.encode_batch(["go"], pad_to=10)
    assert wide.shape == (1, 10) and wide_mask.sum() == 3
    with pytest.raises(InputError, match="pad_to"):
        tokenizer.encode_batch(["go to the sofa"], pad_to=3)
    empty, empty_mask = tokenizer.encode_batch([])
    assert empty.shape == empty_mask.shape == (0, 0)


def test_overflow_error_names_length_and_limit() -> None:
    tok = TextTokenizer(vocab_size=300, max_length=5).fit(CORPUS)
    with pytest.raises(InputError, match=r"encodes to 7 tokens.*max_length is 5"):
        tok.encode("go to the red sofa")
    assert tok.n_truncated_ == 0


def test_overflow_truncate_is_counted_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    tok = TextTokenizer(vocab_size=300, max_length=5, overflow="truncate").fit(CORPUS)
    with caplog.at_level(logging.WARNING, logger="langqd.model._tokenizer"):
        ids = tok.encode("go to the red sofa")
        batch, _ = tok.encode_batch(["go to the red sofa", "go", "the red tile then the sofa"])
    assert ids.tolist() == tok.encode("go to the").tolist()
    assert len(ids) == 5 and batch.shape == (3, 5)
    assert tok.n_truncated_ == 3
    assert any("truncated" in r.getMessage() for r in caplog.records)


def test_save_load_equality(tokenizer: TextTokenizer, tmp_path: Path) -> None:
    path = tokenizer.save(tmp_path / "tok.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == "langqd.tokenizer" and doc["version"] == 1 and doc["settings"]["vocab_size"] == 300
    loaded = TextTokenizer.load(path)
    assert loaded == tokenizer
    assert loaded.vocabulary() == tokenizer.vocabulary()
    for text in CORPUS[:6]:
        np.testing.assert_array_equal(loaded.encode(text), tokenizer.encode(text))
    assert TextTokenizer().fit(["other words entirely"] * 2) != tokenizer


def test_load_rejects_foreign_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="not found"):
        TextTokenizer.load(tmp_path / "missing.json")
    foreign = tmp_path / "foreign.json"
    foreign.write_text(json.dumps({"format": "something", "version": 1}))
    with pytest.raises(FormatError, match=r"not a langqd langqd\.tokenizer file"):
        TextTokenizer.load(foreign)
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"format": "langqd.tokenizer", "version": 1, "settings": {}, "tokenizer": {"x": 1}}))
    with pytest.raises(FormatError, match="invalid tokenizer"):
        TextTokenizer.load(broken)
    with pytest.raises(FormatError, match="version"):
        foreign.write_text(json.dumps({"format": "langqd.tokenizer", "version": 99}))
        TextTokenizer.load(foreign)


def test_decode_rejects_bad_ids(tokenizer: TextTokenizer) -> None:
    with pytest.raises(InputError, match="ids must lie"):
        tokenizer.decode([2, 10_000])
    assert tokenizer.decode([]) == ""


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(VOCAB_WORDS + WORDS + [DESCRIPTOR]), min_size=0, max_size=30))
def test_decode_encode_is_the_normalised_text(words: list[str]) -> None:
    text = " ".join(words)
    expected = SHARED.normalize(text).replace(DESCRIPTOR.lower(), DESCRIPTOR)
    ids = SHARED.encode(text)
    assert SHARED.unk_id not in ids
    assert SHARED.decode(ids) == expected


def test_fit_is_reproducible_across_processes() -> None:
    # the tokenizers WordPiece trainer broke frequency ties in a per-process hash order;
    # our vocabulary learner must give the same ids in every new interpreter
    import subprocess
    import sys

    code = (
        "from langqd.model import TextTokenizer\n"
        "texts = ['go to the fridge then the sofa', 'stay near the start', 'pass north of the bed'] * 5\n"
        "t = TextTokenizer(vocab_size=200, min_frequency=1).fit(texts)\n"
        "print(sorted(t.vocabulary().items()))\n"
    )
    outs = {
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        for _ in range(3)
    }
    assert len(outs) == 1


def test_vocab_size_too_small_for_the_alphabet_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match="vocab_size >= "):
        TextTokenizer(vocab_size=8, min_frequency=1).fit(["abcdefghij klmnop"])
