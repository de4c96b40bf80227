"""Training losses of HVNet (Information 2022, §3.1–3.2) and PVNet (Peng et al., CVPR 2019).

Pure functions of tensors (no state, no ``nn.Module``); each returns a scalar
tensor that keeps the graph.  Shapes follow docs/ARCHITECTURE.md §1: vector fields
``(B, 2K, H, W)`` channels ``[x_0, y_0, …]``, segmentation logits
``(B, 1, H, W)`` (or ``(B, 2, H, W)``), heatmaps ``(B, K, H, W)``, keypoints
``(B, K, 2)`` px.  The HVNet paper's objective is ``L_total = L_vf + L_sg + L_hm``
(§3.2); :func:`total_loss` forms any weighted sum of named terms (weights
from the config) and hands back each term for logging.  Non-finite terms are
returned as they are: the training loop decides what to do with them.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

__all__ = [
    "vector_field_loss",
    "segmentation_loss",
    "heatmap_loss",
    "keypoint_loss",
    "proxy_voting_loss",
    "localizer_loss",
    "total_loss",
]

_HEATMAP_REDUCTIONS = ("mean", "per_keypoint", "sum")


def _tensor(x, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    return x


def _shape(x: torch.Tensor) -> str:
    return f"shape {tuple(x.shape)} dtype {x.dtype}"


def _mask_weights(mask, B: int, H: int, W: int, name: str = "mask") -> torch.Tensor:
    """(B, H, W) or (B, 1, H, W), bool or float weights in [0, 1] → (B, 1, H, W) float."""
    mask = _tensor(mask, name)
    if mask.ndim == 3:
        mask = mask[:, None]
    if mask.ndim != 4 or tuple(mask.shape) != (B, 1, H, W):
        raise ValueError(
            f"{name}: expected shape (B, H, W) or (B, 1, H, W) with (B, H, W) = {(B, H, W)}, got {_shape(mask)}"
        )
    return mask if mask.is_floating_point() else mask.float()


def _keypoint_weights(visibility, B: int, K: int, like: torch.Tensor, name: str = "visibility") -> torch.Tensor:
    """None (all 1), (B, K) bool, or (B, K) float weights λ_k ≥ 0 → (B, K) in ``like``'s dtype."""
    if visibility is None:
        return torch.ones(B, K, dtype=like.dtype, device=like.device)
    visibility = _tensor(visibility, name)
    if tuple(visibility.shape) != (B, K):
        raise ValueError(f"{name}: expected shape (B, K) = {(B, K)}, got {_shape(visibility)}")
    return visibility.to(dtype=like.dtype, device=like.device)


def vector_field_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, beta: float = 1.0) -> torch.Tensor:
    """PVNet's vector-field loss: smooth-L1 over object pixels (HVNet §3.1 ``L_vf``).

    pred, target: (B, 2K, H, W) unit vectors.  mask: (B, H, W) or
    (B, 1, H, W) object pixels (bool, or float weights).  ``beta``: the
    smooth-L1 transition (px-free; 0 gives L1, PVNet uses 1).

    ``Σ smooth_l1(w · (pred − target)) / (Σ w · 2K)``: the sum over the batch,
    normalised by the number of object pixels in the batch times 2K, exactly
    PVNet's ``smooth_l1(pred·w, target·w, sum) / w.sum() / 2K``.  An empty mask
    gives 0 (the denominator is clamped to ≥ 1), still attached to the graph
    (zero gradient).
    """
    pred = _tensor(pred, "pred")
    target = _tensor(target, "target")
    if pred.ndim != 4 or pred.shape[1] == 0 or pred.shape[1] % 2:
        raise ValueError(f"pred: expected shape (B, 2K, H, W) with K ≥ 1, got {_shape(pred)}")
    if target.shape != pred.shape:
        raise ValueError(f"target: expected the shape of pred {tuple(pred.shape)}, got {_shape(target)}")
    if not float(beta) >= 0.0:
        raise ValueError(f"beta: must be ≥ 0, got {beta}")
    B, C, H, W = pred.shape
    w = _mask_weights(mask, B, H, W).to(pred.dtype)
    diff = (pred - target) * w
    total = F.smooth_l1_loss(diff, torch.zeros_like(diff), reduction="sum", beta=float(beta))
    return total / (w.sum().clamp_min(1.0) * C)


def proxy_voting_loss(
    pred: torch.Tensor, keypoints: torch.Tensor, mask: torch.Tensor, beta: float = 1.0, eps: float = 1e-6
) -> torch.Tensor:
    """The differentiable proxy voting loss (DPVL; Yu, Zhuang, Koniusz, Li, "6DoF Object Pose
    Estimation via Differentiable Proxy Voting Loss", 2020): for every object pixel p and keypoint k,
    the distance in px from the keypoint ``x_k`` to the line through p along the predicted vector
    ``v = v_k(p)``, ``d = |v × (x_k − p)| / ‖v‖``, through a smooth L1.

    The vector-field loss weighs a direction error the same at every pixel, but a hypothesis made
    from a pixel r px away misses the keypoint by about r · sin(error): this term weighs each pixel's
    direction by how far its vote lands, which is what the voting (Hough or RANSAC) sees.

    pred: (B, 2K, H, W) vectors, channels ``[x_0, y_0, …]`` (raw: only their direction counts; a
    zero vector gives distance 0 and no gradient).  keypoints: (B, K, 2) px in pred's pixel grid
    (pixel (x, y) at integer x, y, as :func:`hvnet.data.samples.dataset.batch_vector_field`).  mask:
    (B, H, W) or (B, 1, H, W) object pixels (bool or float weights).  ``beta``: the smooth-L1
    transition in px (0 gives L1).

    ``Σ w · smooth_l1(d) / (Σ w · K)``: px per object pixel and keypoint; an empty mask gives 0
    (attached to the graph).
    """
    pred = _tensor(pred, "pred")
    keypoints = _tensor(keypoints, "keypoints")
    if pred.ndim != 4 or pred.shape[1] == 0 or pred.shape[1] % 2:
        raise ValueError(f"pred: expected shape (B, 2K, H, W) with K ≥ 1, got {_shape(pred)}")
    B, C, H, W = pred.shape
    K = C // 2
    if tuple(keypoints.shape) != (B, K, 2):
        raise ValueError(f"keypoints: expected shape (B, K, 2) = {(B, K, 2)}, got {_shape(keypoints)}")
    if not float(beta) >= 0.0:
        raise ValueError(f"beta: must be ≥ 0, got {beta}")
    w = _mask_weights(mask, B, H, W).to(pred.dtype)
    v = pred.view(B, K, 2, H, W)
    vx, vy = v[:, :, 0], v[:, :, 1]
    kp = keypoints.to(pred.dtype)
    xs = torch.arange(W, dtype=pred.dtype, device=pred.device).view(1, 1, 1, W)
    ys = torch.arange(H, dtype=pred.dtype, device=pred.device).view(1, 1, H, 1)
    dx = kp[..., 0].view(B, K, 1, 1) - xs
    dy = kp[..., 1].view(B, K, 1, 1) - ys
    norm = torch.sqrt(vx * vx + vy * vy + eps * eps)
    dist = (vx * dy - vy * dx).abs() / norm
    per_pixel = F.smooth_l1_loss(dist, torch.zeros_like(dist), reduction="none", beta=float(beta))
    return (per_pixel * w).sum() / (w.sum().clamp_min(1.0) * K)


def segmentation_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Object segmentation loss (HVNet §3.1 ``L_sg``), the mean over pixels.

    logits (B, 1, H, W) → binary cross-entropy with logits; target (B, H, W)
    or (B, 1, H, W), bool or float in [0, 1].  logits (B, 2, H, W) (PVNet:
    background, object) → cross-entropy; target (B, H, W) or (B, 1, H, W)
    bool or integer labels in {0, 1}.
    """
    logits = _tensor(logits, "logits")
    target = _tensor(target, "target")
    if logits.ndim != 4 or logits.shape[1] not in (1, 2):
        raise ValueError(f"logits: expected shape (B, 1, H, W) or (B, 2, H, W), got {_shape(logits)}")
    B, C, H, W = logits.shape
    if target.ndim == 4 and target.shape[1] == 1:
        target = target[:, 0]
    if tuple(target.shape) != (B, H, W):
        raise ValueError(
            f"target: expected shape (B, H, W) or (B, 1, H, W) with (B, H, W) = {(B, H, W)}, got {_shape(target)}"
        )
    if C == 1:
        return F.binary_cross_entropy_with_logits(logits[:, 0], target.to(logits.dtype))
    if target.dtype != torch.bool and not bool(torch.all((target == 0) | (target == 1))):
        raise ValueError("target: two-class logits need labels in {0, 1}, got other values")
    return F.cross_entropy(logits, target.long())


def heatmap_loss(
    pred: torch.Tensor, target: torch.Tensor, visibility: torch.Tensor | None = None, reduction: str = "mean"
) -> torch.Tensor:
    """The HVNet paper's heatmap loss ``L_hm = Σ_k Σ_p λ_k (Ĥ_k(p) − H_k(p))²`` (§3.2).

    pred, target: (B, K, H, W).  visibility: (B, K) — bool (the paper: λ_k = 1
    for a visible keypoint, 0 for an invisible one, which then takes no part in
    the loss) or float weights λ_k ≥ 0; None weights every keypoint 1.
    reduction:

    - ``"mean"``: ``Σ λ (Ĥ − H)² / (Σ_{b,k} λ · H · W)``, the mean squared error
      per supervised pixel (independent of batch size and resolution);
    - ``"per_keypoint"``: ``Σ λ (Ĥ − H)² / Σ_{b,k} λ``, the paper's per-map sum
      averaged over the weighted keypoint maps;
    - ``"sum"``: the paper's formula as written, summed over the batch.

    No keypoint with weight > 0 gives 0 (attached to the graph).
    """
    pred = _tensor(pred, "pred")
    target = _tensor(target, "target")
    if pred.ndim != 4 or pred.shape[1] == 0:
        raise ValueError(f"pred: expected shape (B, K, H, W) with K ≥ 1, got {_shape(pred)}")
    if target.shape != pred.shape:
        raise ValueError(f"target: expected the shape of pred {tuple(pred.shape)}, got {_shape(target)}")
    if reduction not in _HEATMAP_REDUCTIONS:
        raise ValueError(f"reduction: expected one of {_HEATMAP_REDUCTIONS}, got {reduction!r}")
    B, K, H, W = pred.shape
    lam = _keypoint_weights(visibility, B, K, pred)
    per_map = ((pred - target) ** 2).sum(dim=(2, 3))  # (B, K)
    total = (lam * per_map).sum()
    if reduction == "sum":
        return total
    denom = lam.sum() * (H * W if reduction == "mean" else 1)
    return total / denom.clamp_min(torch.finfo(pred.dtype).tiny)


def keypoint_loss(
    pred_kp: torch.Tensor, target_kp: torch.Tensor, visibility: torch.Tensor | None = None
) -> torch.Tensor:
    """L1 loss on 2D keypoints (for keypoints from soft, differentiable voting).

    pred_kp, target_kp: (B, K, 2) px.  visibility: (B, K) bool or float weights,
    None = all.  ``Σ λ_k (|Δx| + |Δy|) / (2 Σ λ_k)``: px per coordinate of a
    weighted keypoint; no weighted keypoint gives 0 (attached to the graph).
    """
    pred_kp = _tensor(pred_kp, "pred_kp")
    target_kp = _tensor(target_kp, "target_kp")
    if pred_kp.ndim != 3 or pred_kp.shape[-1] != 2:
        raise ValueError(f"pred_kp: expected shape (B, K, 2), got {_shape(pred_kp)}")
    if target_kp.shape != pred_kp.shape:
        raise ValueError(f"target_kp: expected the shape of pred_kp {tuple(pred_kp.shape)}, got {_shape(target_kp)}")
    B, K, _ = pred_kp.shape
    lam = _keypoint_weights(visibility, B, K, pred_kp)
    err = (pred_kp - target_kp.to(pred_kp.dtype)).abs().sum(-1)  # (B, K)
    return (lam * err).sum() / (2.0 * lam.sum()).clamp_min(torch.finfo(pred_kp.dtype).tiny)


def localizer_loss(logits: torch.Tensor, target: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """The zoom-in localiser's loss: binary cross-entropy (mean over pixels) + soft Dice
    ``1 − (2 Σ p·y + ε) / (Σ p + Σ y + ε)`` per image, averaged.  The Dice term keeps a small
    object (a few per cent of the frame) from being drowned by the background's pixels.
    logits (B, 1, H, W); target (B, H, W) or (B, 1, H, W) in [0, 1]."""
    bce = segmentation_loss(logits, target)
    target = _tensor(target, "target")
    if target.ndim == 4:
        target = target[:, 0]
    p = torch.sigmoid(logits[:, 0])
    y = target.to(p.dtype)
    inter = (p * y).flatten(1).sum(1)
    dice = 1.0 - (2.0 * inter + eps) / (p.flatten(1).sum(1) + y.flatten(1).sum(1) + eps)
    return bce + dice.mean()


def total_loss(
    terms: Mapping[str, torch.Tensor], weights: Mapping[str, float]
) -> tuple[torch.Tensor, dict[str, float]]:
    """Weighted sum of named loss terms: ``Σ weights[name] · terms[name]``.

    terms: name → scalar tensor (e.g. ``{"vector_field": …, "segmentation": …,
    "heatmap": …}``, the HVNet paper's total with all weights 1).  weights: name → float
    ≥ 0, from the config (``loss.weights``); every term needs one (a weight for
    a term that is absent is ignored: optional terms can stay in the config).
    Returns ``(total, log)`` with ``log`` = each term and ``"total"`` as detached
    Python floats.  Non-finite terms propagate into ``total`` (never dropped).
    """
    if not isinstance(terms, Mapping) or not terms:
        raise ValueError(f"terms: expected a non-empty mapping name → scalar tensor, got {terms!r}")
    if "total" in terms:
        raise ValueError("terms: the name 'total' is reserved for the sum")
    total = None
    log: dict[str, float] = {}
    for name, value in terms.items():
        if not isinstance(value, torch.Tensor) or value.numel() != 1:
            raise ValueError(f"terms[{name!r}]: expected a scalar tensor, got {value!r}")
        if name not in weights:
            raise ValueError(f"weights: no weight for loss term {name!r} (weights given: {sorted(weights)})")
        try:
            w = float(weights[name])
        except (TypeError, ValueError):
            raise ValueError(f"weights[{name!r}]: expected a number, got {weights[name]!r}") from None
        if not w >= 0.0 or w == float("inf"):
            raise ValueError(f"weights[{name!r}]: must be a finite number ≥ 0, got {w}")
        value = value.reshape(())
        total = w * value if total is None else total + w * value
        log[name] = float(value.detach())
    log["total"] = float(total.detach())
    return total, log
