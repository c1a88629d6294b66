"""Tests of the all-MiniLM-L6-v2 JAX port (vidbot_jax.text) against PyTorch reference embeddings."""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import text as text_mod
from vidbot_jax.text import EMBED_DIM, TextEncoder, encode, text_encoder_dir

REF_PATH = Path(__file__).resolve().parent / "data" / "text_reference.json"
LONG = (
    "take the red mug from the top shelf of the kitchen cabinet, carry it carefully to the coffee machine "
    "on the counter next to the sink, place it under the spout and press the large round button"
)


@pytest.fixture(scope="module")
def enc() -> TextEncoder:
    return TextEncoder()


@pytest.fixture(scope="module")
def ref() -> dict:
    return json.loads(REF_PATH.read_text())


def _cos(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def test_matches_sentence_transformers_reference(enc: TextEncoder, ref: dict) -> None:
    emb = enc(ref["sentences"], use_cache=False)
    want = np.asarray(ref["embeddings"])
    assert emb.shape == want.shape == (len(ref["sentences"]), EMBED_DIM)
    assert emb.dtype == np.float32
    cos = _cos(emb, want)
    assert cos.min() >= 0.999, dict(zip(ref["sentences"], cos.round(6), strict=True))
    ids, mask = enc.tokenize(ref["sentences"])
    assert mask.sum(1).tolist() == ref["n_tokens"]


def test_unit_norm(enc: TextEncoder, ref: dict) -> None:
    emb = enc(ref["sentences"])
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)


def test_paraphrase_closer_than_different_task(enc: TextEncoder) -> None:
    a, b, c = enc(["open the microwave", "open the microwave door", "pick up the kettle"])
    assert _cos(a, b) > _cos(a, c) + 0.2


def test_cache_hit_returns_identical_array(enc: TextEncoder, monkeypatch: pytest.MonkeyPatch) -> None:
    first = enc(["close the drawer", "pick up the kettle"])
    cached = enc.cached("close the drawer")
    assert cached is not None and not cached.flags.writeable

    def boom(texts: list[str]) -> np.ndarray:
        raise AssertionError(f"cache miss for {texts}")

    monkeypatch.setattr(enc, "_embed", boom)
    again = enc(["pick up the kettle", "close the drawer", "close the drawer"])
    np.testing.assert_array_equal(again, first[[1, 0, 0]])
    again[0] += 1.0  # returned arrays are copies; the cache is untouched
    np.testing.assert_array_equal(enc(["pick up the kettle"])[0], first[1])


@pytest.mark.parametrize("bad", ["", "   ", "\n\t"])
def test_blank_instruction_raises(enc: TextEncoder, bad: str) -> None:
    with pytest.raises(ValueError, match=r"texts\[1\].*empty"):
        enc(["open the microwave", bad])


def test_non_str_raises(enc: TextEncoder) -> None:
    with pytest.raises(ValueError, match=r"texts\[0\].*str"):
        enc([3])
    with pytest.raises(ValueError, match="texts must be a list"):
        enc("open the microwave")


def test_empty_list(enc: TextEncoder) -> None:
    assert enc([]).shape == (0, EMBED_DIM)


def test_padding_invariance(enc: TextEncoder) -> None:
    t = "lift the lid of the pot"
    alone = enc([t], use_cache=False)[0]  # batch 1, length bucket 16
    ids, _ = enc.tokenize([t, LONG])
    assert ids.shape[1] == 64
    in_batch = enc(["open the microwave", LONG, t], use_cache=False)[2]  # batch 4 (1 dummy), bucket 64
    np.testing.assert_allclose(in_batch, alone, atol=2e-6)
    assert _cos(in_batch, alone) > 0.99999


def test_buckets_and_truncation(enc: TextEncoder) -> None:
    ids, mask = enc.tokenize(["open the microwave"])
    assert ids.shape == (1, 16) and ids.dtype == np.int32
    assert ids[0, 0] == 101 and ids[0, mask[0].sum() - 1] == 102  # [CLS] ... [SEP]
    ids, mask = enc.tokenize([" ".join(["microwave"] * 300)])
    assert ids.shape == (1, 128) and mask.sum() == 128 and ids[0, -1] == 102


def test_encode_is_pure_jitted_function(enc: TextEncoder) -> None:
    ids, mask = enc.tokenize(["open the microwave", "pick up the kettle"])
    out = encode(enc.params, jnp.asarray(ids), jnp.asarray(mask))
    assert out.shape == (2, EMBED_DIM) and out.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(out), enc(["open the microwave", "pick up the kettle"]), atol=1e-6)


def test_assets_env_override_and_missing_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VIDBOT_ASSETS", str(tmp_path))
    assert text_encoder_dir() == tmp_path.resolve() / "text_encoder"
    with pytest.raises(FileNotFoundError, match="convert_text_encoder"):
        text_mod.load_params()
    with pytest.raises(FileNotFoundError, match="tokenizer"):
        TextEncoder()


def test_asset_files_at_most_16mb() -> None:
    d = Path(text_mod.__file__).resolve().parents[1] / "assets" / "text_encoder"
    files = [f for f in d.rglob("*") if f.is_file()]
    assert len([f for f in files if f.suffix == ".safetensors"]) >= 3
    assert max(f.stat().st_size for f in files) <= 16 * 1024 * 1024


def test_shipped_embedding_table_matches_the_encoder_and_needs_no_weights(enc) -> None:
    from envs.tasks import TASK_IDS, get_task

    table = text_mod.load_embedding_table(text_mod.embedding_table_path())
    instructions = [get_task(t).instruction for t in TASK_IDS]
    assert set(instructions) <= set(table)
    np.testing.assert_allclose(np.stack([table[t] for t in instructions]), enc(instructions, use_cache=False),
                               atol=1e-6)
    lazy = TextEncoder(lazy=True, table=text_mod.embedding_table_path())
    out = lazy(instructions[:3])
    assert lazy.params is None and out.shape == (3, EMBED_DIM)  # table hits: the weights never loaded
    lazy(["open the oven door"])
    assert lazy.params is not None
