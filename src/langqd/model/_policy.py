"""Deploying a trained transformer as an :class:`langqd.envs.Policy` for a batch of robots.

:class:`TransformerPolicy` holds the model, its tokenizer and its action codec.
:meth:`TransformerPolicy.condition` binds B prompts and B target BDs and returns a
:class:`ConditionedPolicy`, which :func:`langqd.envs.rollout` drives like any other policy:
``reset(B)`` encodes the texts once into a KV cache, and each ``act`` adds the three tokens
of one step (previous action, BD, observation), picks a cluster per head and adds the
predicted offset. Nothing is recomputed and nothing is padded to the context size.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt
import torch
from torch import Tensor

from langqd._core._options import SAMPLINGS, Sampling
from langqd._core._types import FloatArray
from langqd.errors import ConfigError, InputError
from langqd.model._action_codec import KMeansActionCodec
from langqd.model._normalisation import NORMALISATION, Normalisation, normalise_bd, normalise_obs
from langqd.model._outputs import KVCache
from langqd.model._tokenizer import TextTokenizer
from langqd.model._transformer import LanguageBDTransformer

if TYPE_CHECKING:
    from langqd.model._checkpoint import LoadedCheckpoint

__all__ = ["ConditionedPolicy", "ConditionedRobots", "TransformerPolicy", "check_targets", "encode_prompts"]

Overflow = Literal["error", "truncate"]


def encode_prompts(
    tokenizer: TextTokenizer, prompts: Sequence[str], max_text: int, overflow: Overflow
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """(B, L) ids and mask of ``prompts`` within ``max_text`` tokens: over-long ones raise or are truncated.

    ``overflow="truncate"`` keeps the first ``max_text - 1`` tokens and the final ``[SEP]``.
    """
    if isinstance(prompts, str) or len(prompts) == 0:
        raise InputError("prompts must be a non-empty sequence of strings (one per robot), not a single str")
    if tokenizer.overflow != "truncate" and overflow == "truncate":
        tokenizer = copy.copy(tokenizer)  # shares the vocabulary; only the overflow rule differs
        tokenizer.overflow = "truncate"
    ids, mask = tokenizer.encode_batch(list(prompts))
    lengths = mask.sum(axis=1)
    too_long = np.flatnonzero(lengths > max_text)
    if too_long.size:
        if overflow == "error":
            i = int(too_long[0])
            raise InputError(
                f"prompt {i} encodes to {int(lengths[i])} tokens but the model's text budget is {max_text} "
                "(max_text); shorten it or build the policy with overflow='truncate'"
            )
        for row in too_long.tolist():  # keep the first max_text - 1 tokens and the final [SEP]
            ids[row, max_text - 1] = ids[row, int(lengths[row]) - 1]
        ids, mask = ids[:, :max_text], mask[:, :max_text]
    return ids, mask


def check_targets(
    target_bds: npt.ArrayLike, b: int, low: float | npt.NDArray[Any], high: float | npt.NDArray[Any], world: str
) -> npt.NDArray[np.float64]:
    """``target_bds`` as (b, 2) float64 world-frame targets, each finite and within ``[low, high]``.

    ``world`` names the bounds in the error message (e.g. ``"[0, 600]^2"``).
    """
    bds = np.asarray(target_bds, dtype=np.float64)
    if bds.shape != (b, 2):
        raise InputError(f"target_bds must have shape ({b}, 2): one world-frame (x, y) per prompt, got {bds.shape}")
    outside = ~np.isfinite(bds).all(axis=1) | (bds < low).any(axis=1) | (bds > high).any(axis=1)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise InputError(
            f"target BD {i} = {bds[i].tolist()} lies outside the world {world}; "
            "give world-frame (x, y) coordinates inside the maze"
        )
    return bds


class ConditionedRobots:
    """What a policy bound to B prompts shares: its batch size, its step count and its input checks.

    A subclass sets ``text_ids`` (B prompts) and ``_t`` (steps acted since ``reset``).
    """

    text_ids: Tensor
    _t: int

    @property
    def batch_size(self) -> int:
        """B: the number of robots (prompts) this policy drives."""
        return int(self.text_ids.shape[0])

    @property
    def steps_taken(self) -> int:
        """Steps acted since the last ``reset``."""
        return self._t

    def _check_robots(self, n: int) -> None:
        """Refuse a ``reset(n)`` for another number of robots than prompts."""
        if n != self.batch_size:
            raise InputError(
                f"this policy was conditioned on {self.batch_size} prompts but reset for {n} robots; "
                f"simulate n={self.batch_size} robots or condition on {n} prompts"
            )

    def _observations(self, observations: FloatArray, obs_dim: int) -> npt.NDArray[np.float32]:
        """``observations`` as finite (B, obs_dim) float32."""
        obs = np.asarray(observations, dtype=np.float32)
        if obs.shape != (self.batch_size, obs_dim):
            raise InputError(f"observations must have shape ({self.batch_size}, {obs_dim}), got {obs.shape}")
        if not np.isfinite(obs).all():
            raise InputError("observations contain NaN or infinite values")
        return obs


class TransformerPolicy:
    """A trained :class:`LanguageBDTransformer` with its tokenizer and codec, ready to be conditioned.

    Args:
        model: the network; moved to ``device`` and put in ``eval()`` mode.
        tokenizer: the fitted :class:`TextTokenizer` the model was trained with.
        codec: the fitted :class:`KMeansActionCodec` the model was trained with.
        sampling: how a cluster is chosen per head: ``"sample"`` from the softmax (the
            paper), ``"argmax"`` (deterministic) or ``"nucleus"`` (sample among the most
            likely clusters whose probabilities add up to ``top_p``).
        temperature: divides the logits before sampling (``sample`` and ``nucleus``).
        top_p: nucleus mass in (0, 1].
        device: where the model runs and samples (``"cpu"``, ``"cuda"``, ...).
        seed: seeds the sampling generator at every ``reset``: the same seed gives the same
            actions.
        overflow: a prompt longer than the model's text budget (``max_text``) raises
            :class:`InputError` (``"error"``) or keeps its first ``max_text - 1`` tokens and its
            final ``[SEP]`` (``"truncate"``).
        normalisation: the input scaling the model was trained with.
    """

    def __init__(
        self,
        model: LanguageBDTransformer,
        tokenizer: TextTokenizer,
        codec: KMeansActionCodec,
        *,
        sampling: Sampling = "sample",
        temperature: float = 1.0,
        top_p: float = 0.9,
        device: str | torch.device = "cpu",
        seed: int = 0,
        overflow: Overflow = "error",
        normalisation: Normalisation = NORMALISATION,
    ) -> None:
        cfg = model.config
        if sampling not in SAMPLINGS:
            raise ConfigError(f"sampling must be 'sample', 'argmax' or 'nucleus', got {sampling!r}")
        if not temperature > 0:
            raise ConfigError(f"temperature must be > 0 (use sampling='argmax' for greedy), got {temperature}")
        if not 0 < top_p <= 1:
            raise ConfigError(f"top_p must lie in (0, 1], got {top_p}")
        if overflow not in ("error", "truncate"):
            raise ConfigError(f"overflow must be 'error' or 'truncate', got {overflow!r}")
        if not codec.fitted:
            raise ConfigError("the codec is not fitted: pass the codec the model was trained with")
        if codec.n_bins != cfg.head_bins or codec.dim != cfg.action_dim:
            raise ConfigError(
                f"the codec has heads {codec.n_bins} over {codec.dim} action dims but the model expects "
                f"{cfg.head_bins} over {cfg.action_dim}; pass the codec the model was trained with"
            )
        if tokenizer.vocab_size_ > cfg.vocab_size:
            raise ConfigError(
                f"the tokenizer has {tokenizer.vocab_size_} tokens but the model embeds {cfg.vocab_size}; "
                "pass the tokenizer the model was trained with"
            )
        if normalisation.obs_dim != cfg.obs_dim:
            raise ConfigError(
                f"normalisation scales {normalisation.obs_dim} observations, the model takes {cfg.obs_dim}"
            )
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer
        self.codec = codec
        self.sampling: Sampling = sampling
        self.temperature = float(temperature)
        self.top_p = float(top_p)
        self.seed = int(seed)
        self.overflow: Overflow = overflow
        self.normalisation = normalisation
        dtype = next(model.parameters()).dtype
        self.centres = torch.from_numpy(codec.centre_table()).to(device=self.device, dtype=dtype)  # (H, K, D)

    def encode(self, prompts: Sequence[str]) -> tuple[Tensor, Tensor]:
        """(B, L) int64 ids and (B, L) bool mask of the prompts, within the model's text budget."""
        ids, mask = encode_prompts(self.tokenizer, prompts, self.model.config.max_text, self.overflow)
        if not self.model.config.text_mask:  # parity mode: the original pads every text to max_text
            pad = self.model.config.max_text - ids.shape[1]
            ids = np.pad(ids, ((0, 0), (0, pad)), constant_values=self.tokenizer.pad_id)
            mask = np.pad(mask, ((0, 0), (0, pad)), constant_values=False)
        return (
            torch.from_numpy(np.ascontiguousarray(ids)).to(self.device),
            torch.from_numpy(np.ascontiguousarray(mask)).to(self.device),
        )

    @classmethod
    def from_checkpoint(cls, checkpoint: LoadedCheckpoint, **options: Any) -> TransformerPolicy:
        """The policy of a loaded checkpoint, with the input scaling it was trained with.

        ``checkpoint`` is :func:`~langqd.model.load_checkpoint`'s (or
        :func:`~langqd.model.load_pretrained`'s) result; ``options`` are the constructor's
        keywords (``sampling``, ``seed``, ``overflow``, ...). ``normalisation`` defaults to the
        checkpoint's, or :data:`NORMALISATION` when it was saved without one.
        """
        model, tokenizer, codec, meta = checkpoint
        options.setdefault("normalisation", meta.normalisation or NORMALISATION)
        return cls(model, tokenizer, codec, **options)

    def condition(
        self, prompts: Sequence[str], target_bds: npt.ArrayLike, *, seed: int | None = None
    ) -> ConditionedPolicy:
        """Bind B prompts and (B, 2) world-frame target BDs; return the :class:`ConditionedPolicy`.

        Robot i follows ``prompts[i]`` towards ``target_bds[i]``. ``seed`` overrides the
        policy's seed for this batch. Raises :class:`InputError` for a prompt over the text
        budget (with ``overflow="error"``) or a BD that is not finite or outside the world.
        """
        text_ids, text_mask = self.encode(prompts)
        low, high = np.asarray(self.normalisation.bd_low), np.asarray(self.normalisation.bd_high)
        bds = check_targets(target_bds, text_ids.shape[0], low, high, f"[{low.tolist()}, {high.tolist()}]")
        bd = torch.from_numpy(normalise_bd(bds, self.normalisation)).to(
            self.device, next(self.model.parameters()).dtype
        )
        return ConditionedPolicy(self, text_ids, text_mask, bd, self.seed if seed is None else int(seed))

    def choose(self, logits: tuple[Tensor, ...], generator: torch.Generator) -> Tensor:
        """(B, H) int64 cluster ids from per-head (B, bins_h) logits, by the configured sampling."""
        if self.sampling == "argmax":
            return torch.stack([lg.argmax(dim=-1) for lg in logits], dim=-1)
        picks = []
        for lg in logits:
            probs = torch.softmax(lg.float() / self.temperature, dim=-1)  # (B, bins)
            if self.sampling == "nucleus":
                sorted_p, order = probs.sort(dim=-1, descending=True)
                keep = (sorted_p.cumsum(dim=-1) - sorted_p) < self.top_p  # the most likely always kept
                choice = torch.multinomial(sorted_p * keep, 1, generator=generator)  # (B, 1)
                picks.append(order.gather(-1, choice)[:, 0])
            else:
                picks.append(torch.multinomial(probs, 1, generator=generator)[:, 0])
        return torch.stack(picks, dim=-1)

    def __repr__(self) -> str:
        cfg = self.model.config
        return (
            f"TransformerPolicy(n_embd={cfg.n_embd}, window={cfg.window}, sampling={self.sampling!r}, "
            f"temperature={self.temperature}, device={str(self.device)!r})"
        )


class ConditionedPolicy(ConditionedRobots):
    """B robots following B prompts towards B target BDs: an :class:`langqd.envs.Policy`.

    Made by :meth:`TransformerPolicy.condition`. ``reset(n)`` (n must be B) encodes the
    texts once into a KV cache and reseeds the sampler; each ``act(observations)`` takes the
    raw (B, obs_dim) observations and returns (B, action_dim) float32 wheel commands.
    """

    def __init__(self, policy: TransformerPolicy, text_ids: Tensor, text_mask: Tensor, bd: Tensor, seed: int) -> None:
        self.policy = policy
        self.text_ids = text_ids
        self.text_mask = text_mask
        self.bd = bd  # (B, bd_dim) normalised
        self.seed = seed
        self._generator = torch.Generator(device=policy.device)
        self._cache: KVCache | None = None
        self._prev: Tensor | None = None
        self._t = 0

    def reset(self, n: int) -> None:
        """Start an episode of ``n`` robots (must equal the number of prompts): prefill the text, reseed."""
        self._check_robots(n)
        model = self.policy.model.eval()
        self._cache = model.prefill(self.text_ids, self.text_mask, self.bd)
        self._generator.manual_seed(self.seed)
        self._prev = None
        self._t = 0

    def act(self, observations: FloatArray) -> FloatArray:
        """(B, obs_dim) raw observations -> (B, action_dim) float32 actions in wheel units."""
        if self._cache is None:
            raise InputError("call reset(n) before act(observations)")
        policy = self.policy
        cfg = policy.model.config
        obs = self._observations(observations, cfg.obs_dim)
        with torch.inference_mode():
            obs_t = torch.from_numpy(normalise_obs(obs, policy.normalisation)).to(policy.device, self.bd.dtype)
            out = policy.model.step(self._cache, self.bd, obs_t, self._prev, self._t)
            ids = policy.choose(out.logits, self._generator)  # (B, H)
            action = out.actions(ids, policy.centres)  # (B, action_dim)
        self._prev = action
        self._t += 1
        result: FloatArray = action.float().cpu().numpy()
        return result

    def __repr__(self) -> str:
        return f"ConditionedPolicy(robots={self.batch_size}, steps_taken={self._t}, seed={self.seed})"
