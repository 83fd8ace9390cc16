from __future__ import annotations

from typing import Any

import pytest
import torch
from pydantic import ValidationError

from langqd.errors import InputError
from langqd.model import KVCache, LanguageBDTransformer, ModelOutput, TransformerConfig

torch.set_num_threads(2)

VOCAB = 40


def tiny(**overrides: Any) -> TransformerConfig:
    values: dict[str, Any] = {
        "vocab_size": VOCAB,
        "n_embd": 32,
        "n_head": 4,
        "n_layer": 2,
        "max_text": 12,
        "max_steps": 80,
        "dropout": 0.0,
        "cls_hidden": 16,
        "offset_hidden": 32,
    }
    values.update(overrides)
    return TransformerConfig(**values)


def batch(b: int = 3, length: int = 9, steps: int = 10, seed: int = 0) -> dict[str, torch.Tensor]:
    """A batch with texts of different lengths (right-padded with id 0)."""
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(5, VOCAB, (b, length), generator=g)
    lengths = torch.tensor([length, 5, 3, 7, 2, 4][:b])
    mask = torch.arange(length)[None, :] < lengths[:, None]
    ids[~mask] = 0
    return {
        "text_ids": ids,
        "text_mask": mask,
        "bd": torch.rand(b, 2, generator=g),
        "obs": torch.rand(b, steps, 5, generator=g),
        "actions": 4 * torch.rand(b, steps, 2, generator=g) - 2,
    }


def loud(model: LanguageBDTransformer, seed: int = 0) -> LanguageBDTransformer:
    """Re-draw the weights at unit scale: GPT-2's 0.02 init gives ~1e-4 outputs, too small to compare."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=g)
            if p.ndim == 2:
                p.copy_(noise / p.shape[1] ** 0.5)
            elif "ln" in name:
                p.copy_(1.0 + 0.1 * noise)
            else:
                p.copy_(0.1 * noise)
    return model.eval()


def run(model: LanguageBDTransformer, data: dict[str, torch.Tensor], **kw: Any) -> ModelOutput:
    with torch.inference_mode():
        out: ModelOutput = model(data["text_ids"], data["text_mask"], data["bd"], data["obs"], data["actions"], **kw)
    return out


def flat(out: ModelOutput) -> list[torch.Tensor]:
    return [*out.logits, *out.offsets]


def max_diff(a: ModelOutput, b: ModelOutput) -> float:
    return max(float((x - y).detach().abs().max()) for x, y in zip(flat(a), flat(b), strict=True))


# -- configuration --------------------------------------------------------------------------------
def test_paper_preset_has_the_papers_parameter_count() -> None:
    cfg = TransformerConfig.paper(1500)
    assert (cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.max_text, cfg.max_steps) == (360, 2, 4, 226, 400)
    assert cfg.context == 1426 and cfg.dropout == 0.1 and not cfg.bias
    n = LanguageBDTransformer(cfg).num_parameters()
    assert n == 8_355_992
    assert abs(n - 8.38e6) / 8.38e6 < 0.02


def test_cpu_preset_is_small_and_dropout_free() -> None:
    cfg = TransformerConfig.cpu(300, max_steps=100)
    assert cfg.window == 64 and cfg.dropout == 0.0 and cfg.n_embd == 128 and cfg.max_steps == 100
    assert LanguageBDTransformer(cfg).num_parameters() < 1_500_000


@pytest.mark.parametrize(
    "bad",
    [
        {"n_head": 5},
        {"head_bins": (4, 4, 4)},
        {"head_bins": (4, 0)},
        {"position_table": 5},
        {"timestep_table": 10},
        {"window": 0},
        {"dropout": 1.0},
    ],
)
def test_invalid_configs_are_refused(bad: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        tiny(**bad)


def test_config_is_frozen_and_round_trips() -> None:
    cfg = tiny(window=4, head_bins=(6,))
    with pytest.raises(ValidationError):
        cfg.n_embd = 64  # type: ignore[misc]
    assert TransformerConfig.model_validate(cfg.model_dump(mode="json")) == cfg
    assert cfg.head_dims == (2,) and tiny().head_dims == (1, 1)


# -- forward --------------------------------------------------------------------------------------
@pytest.mark.parametrize(("bins", "dims"), [((4, 4), (1, 1)), ((3, 5), (1, 1)), ((6,), (2,))])
def test_forward_shapes_follow_the_binning(bins: tuple[int, ...], dims: tuple[int, ...]) -> None:
    model = LanguageBDTransformer(tiny(head_bins=bins)).eval()
    out = run(model, batch(steps=6))
    assert [tuple(lg.shape) for lg in out.logits] == [(3, 6, k) for k in bins]
    assert [tuple(o.shape) for o in out.offsets] == [(3, 6, k, d) for k, d in zip(bins, dims, strict=True)]
    ids = out.argmax()
    assert ids.shape == (3, 6, len(bins))
    assert out.offsets_for(ids).shape == (3, 6, 2)


def test_same_seed_same_weights() -> None:
    a, b, c = (LanguageBDTransformer(tiny(), seed=s).state_dict() for s in (3, 3, 4))
    assert all(torch.equal(a[name], b[name]) for name in a)
    assert not all(torch.equal(a[name], c[name]) for name in a)


def test_prediction_at_step_t_never_sees_its_own_action_or_the_future() -> None:
    model = loud(LanguageBDTransformer(tiny()))
    data = batch(steps=8)
    base = run(model, data)
    t = 4
    changed = {**data, "actions": data["actions"].clone()}
    changed["actions"][:, t] += 1.0
    out = run(model, changed)
    for x, y in zip(flat(base), flat(out), strict=True):
        assert torch.equal(x[:, : t + 1], y[:, : t + 1])
        assert not torch.allclose(x[:, t + 1], y[:, t + 1])
    changed_obs = {**data, "obs": data["obs"].clone()}
    changed_obs["obs"][:, t] += 1.0
    out = run(model, changed_obs)
    assert torch.equal(base.logits[0][:, :t], out.logits[0][:, :t])
    assert not torch.allclose(base.logits[0][:, t], out.logits[0][:, t])


def test_text_padding_is_invisible_with_text_mask_and_visible_in_parity_mode() -> None:
    data = batch(steps=5)
    padded = {
        **data,
        "text_ids": torch.nn.functional.pad(data["text_ids"], (0, 3)),
        "text_mask": torch.nn.functional.pad(data["text_mask"], (0, 3)),
    }
    model = loud(LanguageBDTransformer(tiny()))
    assert max_diff(run(model, data), run(model, padded)) < 1e-5
    parity = loud(LanguageBDTransformer(tiny(text_mask=False)))
    assert max_diff(run(parity, data), run(parity, padded)) > 1e-4
    # parity mode ignores the mask: the output is the unmasked one
    assert max_diff(run(parity, data), run(parity, {**data, "text_mask": None})) == 0.0  # type: ignore[dict-item]


def test_a_window_limits_attention_to_the_last_w_steps() -> None:
    # one layer: each layer looks W steps back, so n_layer layers reach n_layer * (W - 1) + 1 steps
    w, steps, t = 4, 12, 9
    model = loud(LanguageBDTransformer(tiny(window=w, n_layer=1)))
    data = batch(steps=steps)
    full = run(model, data)
    lo = t - w + 1
    cut = {**data, "obs": data["obs"][:, lo : t + 1], "actions": data["actions"][:, lo : t + 1]}
    local = run(model, cut, t0=lo)
    for x, y in zip(flat(full), flat(local), strict=True):
        assert float((x[:, t] - y[:, -1]).abs().max()) < 1e-5
    # and an unwindowed model with the same weights does see further back
    unbanded = LanguageBDTransformer(tiny(n_layer=1)).eval()
    unbanded.load_state_dict(model.state_dict())
    assert max_diff(run(unbanded, data), full) > 1e-4


def test_t0_shifts_the_timestep_embedding() -> None:
    model = loud(LanguageBDTransformer(tiny()))
    data = batch(steps=4)
    assert max_diff(run(model, data, t0=0), run(model, data, t0=torch.tensor([0, 0, 0]))) == 0.0
    assert max_diff(run(model, data, t0=0), run(model, data, t0=5)) > 1e-4


def test_dropout_training_forward_runs_and_differs_from_eval() -> None:
    model = LanguageBDTransformer(tiny(dropout=0.1, window=3))
    data = batch(steps=6)
    torch.manual_seed(0)
    train_out = model(data["text_ids"], data["text_mask"], data["bd"], data["obs"], data["actions"])
    train_out.logits[0].sum().backward()
    assert all(p.grad is not None for p in model.cluster_heads[0].parameters())
    assert max_diff(train_out, run(model.eval(), data)) > 0


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"text_ids": torch.zeros(3, 13, dtype=torch.int64)}, "budget"),
        ({"text_ids": torch.full((3, 9), VOCAB)}, "vocab_size"),
        ({"obs": torch.zeros(3, 10, 4)}, "obs must"),
        ({"actions": torch.zeros(3, 9, 2)}, "actions must"),
        ({"bd": torch.zeros(3, 3)}, "bd must"),
        ({"text_mask": torch.ones(3, 9)}, "text_mask"),
    ],
)
def test_forward_rejects_bad_inputs(change: dict[str, torch.Tensor], match: str) -> None:
    model = loud(LanguageBDTransformer(tiny()))
    with pytest.raises(InputError, match=match):
        run(model, {**batch(), **change})


def test_steps_beyond_max_steps_are_refused() -> None:
    model = LanguageBDTransformer(tiny(max_steps=12)).eval()
    with pytest.raises(InputError, match="max_steps"):
        run(model, batch(steps=10), t0=3)


# -- KV cache -------------------------------------------------------------------------------------
def roll_with_cache(
    model: LanguageBDTransformer, data: dict[str, torch.Tensor], mask: bool
) -> tuple[list[ModelOutput], KVCache]:
    steps = data["obs"].shape[1]
    cache = model.prefill(data["text_ids"], data["text_mask"] if mask else None, data["bd"])
    outs = []
    for t in range(steps):
        prev = None if t == 0 else data["actions"][:, t - 1]
        outs.append(model.step(cache, data["bd"], data["obs"][:, t], prev, t))
    return outs, cache


@pytest.mark.parametrize("window", [None, 4])
@pytest.mark.parametrize("text_mask", [True, False])
def test_kv_cache_steps_equal_the_full_forward(window: int | None, text_mask: bool) -> None:
    # 70 steps make the unwindowed cache grow past its first allocation; 30 steps make the
    # windowed one compact several times
    steps = 70 if window is None else 30
    model = loud(LanguageBDTransformer(tiny(window=window, text_mask=text_mask)), seed=1)
    data = batch(b=3, length=9, steps=steps, seed=2)
    full = run(model, data if text_mask else {**data, "text_mask": None})  # type: ignore[dict-item]
    outs, cache = roll_with_cache(model, data, text_mask)
    worst = 0.0
    for t, out in enumerate(outs):
        for x, y in zip(flat(out), flat(full), strict=True):
            assert x.shape == y[:, t].shape
            worst = max(worst, float((x - y[:, t]).abs().max()))
    assert worst <= 1e-5
    assert cache.next_step == steps
    if window is not None:  # the rolling cache stays bounded: text + band + a little slack
        assert cache.capacity <= 9 + 3 * (window + 3)
        assert cache.cached_steps <= window + 2
    else:
        assert cache.length == 9 + 3 * steps - 1


def test_kv_cache_matches_a_joint_head_and_text_budget_prompt() -> None:
    model = loud(LanguageBDTransformer(tiny(head_bins=(6,), window=3)), seed=5)
    data = batch(b=2, length=12, steps=9)
    full = run(model, data)
    outs, _ = roll_with_cache(model, data, True)
    for t, out in enumerate(outs):
        assert float((out.offsets[0] - full.offsets[0][:, t]).abs().max()) <= 1e-5


def test_the_prefill_bd_embedding_is_reused_only_for_that_bd() -> None:
    # prefill memoises bd_embedding(bd); a step given another BD must embed that one instead
    model = loud(LanguageBDTransformer(tiny()), seed=3)
    data = batch(b=2, length=5, steps=3, seed=4)
    other = {**data, "bd": data["bd"].flip(0)}
    full = run(model, other)
    cache = model.prefill(data["text_ids"], data["text_mask"], data["bd"])  # memo for the first BD
    for t in range(3):
        prev = None if t == 0 else other["actions"][:, t - 1]
        out = model.step(cache, other["bd"], other["obs"][:, t], prev, t)
        assert float((out.logits[0] - full.logits[0][:, t]).abs().max()) <= 1e-5


def test_step_checks_its_arguments() -> None:
    model = loud(LanguageBDTransformer(tiny()))
    data = batch(steps=3)
    cache = model.prefill(data["text_ids"], data["text_mask"], data["bd"])
    with pytest.raises(InputError, match="in order"):
        model.step(cache, data["bd"], data["obs"][:, 0], None, 1)
    with pytest.raises(InputError, match="prev_action"):
        model.step(cache, data["bd"], data["obs"][:, 0], data["actions"][:, 0], 0)
    with pytest.raises(InputError, match="obs_t"):
        model.step(cache, data["bd"], data["obs"][:1, 0], None, 0)
    model.step(cache, data["bd"], data["obs"][:, 0], None, 0)
    with pytest.raises(InputError, match="prev_action"):
        model.step(cache, data["bd"], data["obs"][:, 1], None, 1)


# -- conditioning options -------------------------------------------------------------------------
def test_without_action_inputs_no_output_depends_on_past_actions() -> None:
    data = batch(steps=8, seed=6)
    other = {**data, "actions": -data["actions"]}
    blind = loud(LanguageBDTransformer(tiny(action_inputs=False)), seed=7)
    assert max_diff(run(blind, data), run(blind, other)) == 0.0
    seeing = loud(LanguageBDTransformer(tiny()), seed=7)  # the paper: the same weights do read them
    assert max_diff(run(seeing, data), run(seeing, other)) > 1e-3
    # the KV cache zeroes them the same way: its steps equal the blind full forward
    outs, _ = roll_with_cache(blind, other, True)
    full = run(blind, data)
    for t, out in enumerate(outs):
        assert float((out.logits[0] - full.logits[0][:, t]).abs().max()) <= 1e-5


def test_bd_fourier_features_keep_weight_names_and_see_fine_bd_differences() -> None:
    plain, fourier = tiny(), tiny(bd_frequencies=6)
    model = loud(LanguageBDTransformer(fourier), seed=8)
    names = set(LanguageBDTransformer(plain).state_dict())
    assert set(model.state_dict()) == names  # the frequencies are a fixed buffer, not saved
    assert model.bd_embedding.fc1.in_features == 2 * (1 + 2 * 6)
    bd = torch.tensor([[0.30, 0.70]])
    shifted = bd + torch.tensor([[1.0 / 64, 0.0]])
    with torch.inference_mode():
        raw = model.bd_embedding(bd)
        near = model.bd_embedding(shifted)
        # the highest octave turns a 1/64 shift into a quarter period: features move by O(1)
        waves = lambda b: torch.sin(b[..., None] * torch.pi * 2.0 ** torch.arange(6))  # noqa: E731
        assert float((waves(shifted) - waves(bd)).abs().max()) > 0.5
    assert float((near - raw).abs().max()) > 0.0
    outs, _ = roll_with_cache(model, batch(steps=5, seed=9), True)
    full = run(model, batch(steps=5, seed=9))
    for t, out in enumerate(outs):
        assert float((out.logits[0] - full.logits[0][:, t]).abs().max()) <= 1e-5


@pytest.mark.parametrize("bad", [{"bd_frequencies": -1}, {"bd_frequencies": 17}])
def test_bd_frequencies_are_bounded(bad: dict[str, Any]) -> None:
    with pytest.raises(ValidationError, match="bd_frequencies"):
        tiny(**bad)
