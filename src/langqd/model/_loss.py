"""Training loss and validation criterion of the transformer (SPEC section 6).

Each action is a cluster per head plus an offset (:class:`~langqd.model.KMeansActionCodec`).
The loss of a batch is

    focal + lam * offset

* ``focal``: the focal loss (gamma 2) of every head's logits on the true cluster, averaged
  over heads and over the (unmasked) B x T steps;
* ``offset``: the squared error between the true action and ``centre(true ids) + offset
  predicted for the true clusters``, averaged over action dimensions and steps.

The validation criterion keeps the focal term but scores the action the model would
actually output with argmax decoding: centre and offset of the *predicted* clusters.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from langqd.errors import InputError
from langqd.model._outputs import ModelOutput

__all__ = ["LossParts", "action_loss", "focal_loss", "validation_criterion"]


class LossParts(NamedTuple):
    """A loss and its two terms: ``total = focal + lam * offset`` (0-d tensors; ``total`` carries gradients)."""

    total: Tensor
    focal: Tensor
    offset: Tensor


def _focal_terms(logits: Tensor, target: Tensor, gamma: float) -> Tensor:
    """Per-element focal loss ``-(1 - p_t)^gamma * log p_t``: (..., K) logits, (...) targets -> (...)."""
    if logits.shape[:-1] != target.shape:
        raise InputError(f"logits (..., K) and target (...) disagree: {tuple(logits.shape)} vs {tuple(target.shape)}")
    if gamma < 0:
        raise InputError(f"gamma must be >= 0 (0 gives the cross-entropy), got {gamma}")
    log_p = F.log_softmax(logits.float(), dim=-1).gather(-1, target.long()[..., None]).squeeze(-1)
    if gamma == 0:
        return -log_p
    return -((1.0 - log_p.exp()) ** gamma) * log_p


def focal_loss(logits: Tensor, target: Tensor, gamma: float = 2.0) -> Tensor:
    """Mean focal loss of (..., K) ``logits`` on (...) integer ``target`` classes.

    ``gamma = 0`` is the cross-entropy; larger values down-weight well-classified elements.
    """
    return _focal_terms(logits, target, gamma).mean()


def _masked_mean(values: Tensor, mask: Tensor | None) -> Tensor:
    """Mean of (B, T) ``values`` over the True entries of ``mask`` (all of them when None; 0 if none)."""
    if mask is None:
        return values.mean()
    weight = mask.to(values.dtype)
    return (values * weight).sum() / weight.sum().clamp_min(1.0)


def _check(output: ModelOutput, action_ids: Tensor, actions: Tensor, centres: Tensor, mask: Tensor | None) -> None:
    heads = len(output.logits)
    lead = tuple(output.logits[0].shape[:-1])
    if tuple(action_ids.shape) != (*lead, heads):
        raise InputError(f"action_ids must have shape {(*lead, heads)} (steps, heads), got {tuple(action_ids.shape)}")
    if tuple(actions.shape[:-1]) != lead:
        raise InputError(f"actions must have shape {(*lead, 'action_dim')}, got {tuple(actions.shape)}")
    if centres.ndim != 3 or centres.shape[0] != heads or centres.shape[2] != actions.shape[-1]:
        raise InputError(
            f"centres must be the codec's ({heads}, max_bins, {actions.shape[-1]}) table, got {tuple(centres.shape)}; "
            "use torch.from_numpy(codec.centre_table())"
        )
    if mask is not None and (tuple(mask.shape) != lead or mask.dtype != torch.bool):
        raise InputError(
            f"mask must be a {lead} bool tensor (True = count the step), got {mask.dtype} {tuple(mask.shape)}"
        )


def _focal_term(output: ModelOutput, action_ids: Tensor, gamma: float, mask: Tensor | None) -> Tensor:
    per_head = [_focal_terms(lg, action_ids[..., h], gamma) for h, lg in enumerate(output.logits)]
    return _masked_mean(torch.stack(per_head, dim=-1).mean(dim=-1), mask)  # mean over heads, then steps


def action_loss(
    output: ModelOutput,
    action_ids: Tensor,
    actions: Tensor,
    centres: Tensor,
    *,
    lam: float = 1.0,
    gamma: float = 2.0,
    mask: Tensor | None = None,
) -> LossParts:
    """The training loss: focal on the true clusters + ``lam`` x squared error with the true clusters' offsets.

    Args:
        output: the model's (B, T, ...) :class:`~langqd.model.ModelOutput`.
        action_ids: (B, T, H) int64 true cluster ids (the codec's ``encode``).
        actions: (B, T, action_dim) true actions in wheel units.
        centres: (H, max_bins, action_dim) centre table, ``torch.from_numpy(codec.centre_table())``
            on the model's device.
        lam: weight of the offset term.
        gamma: focal exponent (0: cross-entropy).
        mask: (B, T) bool, True on the steps to count (e.g. real, unpadded steps); None counts all.

    Returns:
        :class:`LossParts` ``(total, focal, offset)``, each a mean over the counted steps.
    """
    _check(output, action_ids, actions, centres, mask)
    focal = _focal_term(output, action_ids, gamma, mask)
    predicted = output.actions(action_ids, centres.to(device=actions.device, dtype=actions.dtype))  # (B, T, D)
    offset = _masked_mean(((actions.float() - predicted.float()) ** 2).mean(dim=-1), mask)
    return LossParts(focal + lam * offset, focal, offset)


def validation_criterion(
    output: ModelOutput,
    action_ids: Tensor,
    actions: Tensor,
    centres: Tensor,
    *,
    lam: float = 1.0,
    gamma: float = 2.0,
    mask: Tensor | None = None,
) -> LossParts:
    """Model-selection score: like :func:`action_loss`, but the action term uses the *predicted* clusters.

    The predicted action is ``centre(argmax ids) + offset(argmax ids)``, what the policy outputs
    with ``sampling="argmax"``; the focal term is unchanged. Arguments as in :func:`action_loss`.
    """
    _check(output, action_ids, actions, centres, mask)
    focal = _focal_term(output, action_ids, gamma, mask)
    predicted = output.actions(output.argmax(), centres.to(device=actions.device, dtype=actions.dtype))  # (B, T, D)
    offset = _masked_mean(((actions.float() - predicted.float()) ** 2).mean(dim=-1), mask)
    return LossParts(focal + lam * offset, focal, offset)
