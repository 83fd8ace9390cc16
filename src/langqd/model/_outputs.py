"""The transformer's per-head outputs (:class:`ModelOutput`) and its incremental deployment state (:class:`KVCache`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from langqd.errors import InputError

__all__ = ["KVCache", "ModelOutput", "lookup_centres"]


class ModelOutput(NamedTuple):
    """What the heads read at each observation token: cluster logits and offsets, one entry per head.

    ``logits[h]`` has shape (..., bins_h): the scores of head h's clusters. ``offsets[h]`` has
    shape (..., bins_h, dims_h): for every cluster of head h, the offset of the action
    dimensions that head decides (``dims_h = 1`` per dimension, ``action_dim`` for a joint
    head). So the paper's 2 heads x 4 clusters predict 2 x 4 x 1 numbers, every one of them
    used. Leading dimensions are (B, T) from :meth:`LanguageBDTransformer.forward` and (B,)
    from :meth:`LanguageBDTransformer.step`.
    """

    logits: tuple[Tensor, ...]
    offsets: tuple[Tensor, ...]

    def argmax(self) -> Tensor:
        """(..., H) int64: the most likely cluster of each head."""
        return torch.stack([lg.argmax(dim=-1) for lg in self.logits], dim=-1)

    def offsets_for(self, ids: Tensor) -> Tensor:
        """(..., H) cluster ids -> (..., action_dim): the predicted offsets of those clusters."""
        if ids.shape[-1] != len(self.offsets) or ids.shape[:-1] != self.offsets[0].shape[:-2]:
            raise InputError(
                f"ids must have shape {(*self.offsets[0].shape[:-2], len(self.offsets))} (leading dims, heads), "
                f"got {tuple(ids.shape)}"
            )
        parts = []
        for h, off in enumerate(self.offsets):  # off: (..., bins_h, dims_h)
            index = ids[..., h, None, None].expand(*off.shape[:-2], 1, off.shape[-1])  # (..., 1, dims_h)
            parts.append(off.gather(-2, index).squeeze(-2))  # (..., dims_h)
        return torch.cat(parts, dim=-1)

    def actions(self, ids: Tensor, centres: Tensor) -> Tensor:
        """(..., action_dim) actions ``centre(ids) + offset(ids)``.

        ``centres`` is the codec's (H, max_bins, action_dim) table
        (``torch.from_numpy(codec.centre_table())``): the centre of ``ids`` is the sum over
        heads h of ``centres[h, ids[..., h]]``.
        """
        return lookup_centres(centres, ids) + self.offsets_for(ids)


def lookup_centres(centres: Tensor, ids: Tensor) -> Tensor:
    """(H, max_bins, D) centre table and (..., H) ids -> (..., D): ``sum_h centres[h, ids[..., h]]``."""
    if centres.ndim != 3 or ids.shape[-1] != centres.shape[0]:
        raise InputError(
            f"centres must be the codec's (H, max_bins, D) table with H = ids.shape[-1] = {ids.shape[-1]}, "
            f"got {tuple(centres.shape)}; use torch.from_numpy(codec.centre_table())"
        )
    heads = torch.arange(centres.shape[0], device=ids.device)
    return centres[heads, ids].sum(dim=-2)  # (..., H, D) -> (..., D)


@dataclass(eq=False)
class KVCache:
    """Keys and values of every layer for the tokens seen so far; :meth:`LanguageBDTransformer.step` extends it.

    The buffers hold ``capacity`` slots and grow by doubling; the first ``n_text`` slots are
    the text, then three slots per step. With a window, slots older than the band are dropped
    (compacted away) before the buffers would grow, so their size stays bounded; until then
    they are masked, which keeps every output equal to the banded full forward.
    """

    keys: list[Tensor]  # per layer (B, n_head, capacity, head_dim)
    values: list[Tensor]  # per layer (B, n_head, capacity, head_dim)
    slot_step: Tensor  # (capacity,) int64: the step of each trajectory slot, -1 for text and free slots
    text_valid: Tensor | None  # (B, n_text) bool, True on attended text; None: all text attended
    n_text: int
    length: int = 0  # filled slots
    next_step: int = 0  # the step the next call to step() must process
    bd: Tensor | None = None  # (B, bd_dim) the BD given to prefill, whose embedding is memoised
    bd_embedded: Tensor | None = None  # (B, E) bd_embedding(bd): the BD is the same at every step

    @property
    def batch_size(self) -> int:
        """B: the number of sequences (robots) in the cache."""
        return int(self.keys[0].shape[0])

    @property
    def capacity(self) -> int:
        """Slots currently allocated."""
        return int(self.keys[0].shape[2])

    @property
    def cached_steps(self) -> int:
        """Number of distinct trajectory steps whose tokens are held."""
        steps = self.slot_step[self.n_text : self.length]
        return int(torch.unique(steps).numel()) if steps.numel() else 0
