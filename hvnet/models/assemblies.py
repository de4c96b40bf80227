"""The two networks compared in the HVNet paper: HVNet and its PVNet baseline.

* :class:`HVNet` = :class:`~hvnet.models.resnet_stage.VectorFieldStage` (stage 1)
  + :class:`~hvnet.models.confidence.ConfidenceNet` (stage 2, heatmaps) +
  :func:`hvnet.voting.hough_voting` (HVNet §3).
* :class:`PVNet` = the same stage 1 + :func:`hvnet.voting.ransac_voting` (Peng et al. 2019).

Both ``forward(image (B, 3, H, W) float, ImageNet-normalised, vote=True)`` return
a dict of tensors, never losses (docs/ARCHITECTURE.md §2).  Keys (H, W = the input's):

==================  ==================  =====================================================
key                 shape               meaning
==================  ==================  =====================================================
``seg_logits``      (B, S, H, W)        S = 1 (sigmoid) or 2 (softmax), ``stage1.seg_channels``
``mask``            (B, 1, H, W)        object probability
``vectors``         (B, 2K, H, W)       stage-1 head output (raw unless ``normalize_vectors``)
``heatmaps``        (B, K, H, W)        HVNet only: sigmoid heatmaps in [0, 1]
``heatmap_logits``  (B, K, H, W)        HVNet only: their logits
``keypoints``       (B, K, 2)           px [x, y] (voting)
``scores``          (B, K)              HVNet: winning Hough score; PVNet: inlier ratio
``confidence``      (B, K)              in [0, 1]: HVNet's voting confidence; PVNet: inlier ratio
``covariance``      (B, K, 2, 2)        px², for uncertainty-weighted PnP
``valid``           (B, K) bool         False: empty mask / no consensus (values finite)
==================  ==================  =====================================================

``vote=False`` (or :meth:`forward_train`) skips voting for training speed.  Both
assemblies are :class:`~hvnet.models.contract.KeypointModel` s (the model contract): HVNet
outputs keypoints (``output_contract = "keypoints"``: its graph votes; fields ``mask``,
``vectors``, ``heatmaps``; stages ``joint``, ``stage1`` — stage 1 alone, RANSAC voting in
validation —, ``confidence``), PVNet a vector field (``"vector_field"``: RANSAC voting outside
its graph; stages ``joint``, ``stage1``, the same training).  ``forward(image, vote=False,
stage=…)`` → the keys above up to ``heatmap_logits`` (HVNet's heatmaps not in ``stage1``, nor with
``heatmaps=False``); ``forward(image, vote=True)`` adds ``keypoints``, ``scores``,
``confidence``, ``covariance`` and ``valid``; ``voting`` (a plain dict of the voting's keyword
arguments; PVNet also has them as ``ransac_params``, a :class:`~hvnet.pose.RansacParams`),
``freeze_stage1``, ``stage1``, ``num_keypoints``, ``keypoints_3d``, ``hparams``.
``predicts_heatmaps`` (HVNet True, PVNet False) stays for code that asks it; the engine asks the
contract.

HVNet's confidence net sees the stage-1 output as ``[unit(vectors), mask]`` (2K + 1
channels; unit vectors because the voting uses only their directions, and
bounded inputs), plus the stage-1 decoder features when ``confidence_features``.
RANSAC voting runs without gradient; Hough voting keeps the graph (``mode="soft"``
is differentiable end to end, for a keypoint loss).

Sharing stage 1 — the fair comparison: ``PVNet.from_stage1(hvnet)`` (the contract's
``hvnet.as_vector_field_model()``) and ``HVNet.from_stage1(pvnet)`` build the other assembly around the *same*
stage-1 module (same parameters, not a copy; ``copy=True`` deep-copies), so a
stage-1 checkpoint serves both.  Stage-wise training: ``freeze_stage1()`` stops
stage-1 gradients and keeps its BatchNorm in eval mode (the module is shared,
so freezing affects every assembly holding it).

Config: ``configs/model/hvnet.yaml`` / ``pvnet.yaml`` (``_target_`` = these
classes); ``model.backbone.weights=PATH`` loads a local torchvision resnet18
``state_dict``.  ``hparams`` holds the constructor arguments as plain Python
(for self-describing checkpoints: ``HVNet(**hparams)`` rebuilds the architecture).
"""

from __future__ import annotations

import copy as _copy
from collections.abc import Mapping

import torch
from torch import nn

from hvnet.common.checks import as_float_array, check_finite, check_shape
from hvnet.common.plain import to_plain
from hvnet.models.confidence import ConfidenceNet
from hvnet.models.contract import KeypointModel
from hvnet.models.localizer import Localizer
from hvnet.models.norm import apply_norm, check_norm, norm_of
from hvnet.models.resnet_stage import VectorFieldStage, unit_vectors
from hvnet.pose.contract import KEYPOINTS, VECTOR_FIELD
from hvnet.pose.postprocess import RansacParams
from hvnet.voting import hough_voting, ransac_voting

__all__ = ["HVNet", "PVNet"]


def _voting_args(voting, what: str) -> dict:
    """The ``voting`` argument as a plain dict (hparams, checkpoints)."""
    plain = to_plain(voting or {}, where="voting")
    if not isinstance(plain, dict):
        raise ValueError(f"voting: expected a mapping of {what} arguments, got {type(voting).__name__}")
    return plain


def _build_stage1(num_keypoints: int, backbone, stage1) -> VectorFieldStage:
    if isinstance(stage1, VectorFieldStage):
        if stage1.num_keypoints != num_keypoints:
            raise ValueError(f"stage1: has {stage1.num_keypoints} keypoints, the model {num_keypoints}")
        bb = to_plain(backbone or {})
        if bb.get("weights") not in (None, "") or bb.get("output_stride", stage1.output_stride) != stage1.output_stride:
            raise ValueError(f"backbone: {bb} conflicts with the given (already built) stage1 module")
        return stage1
    if stage1 is not None and not isinstance(stage1, Mapping):
        raise ValueError(
            f"stage1: expected a VectorFieldStage or a mapping of its arguments, got {type(stage1).__name__}"
        )
    kwargs = to_plain(stage1 or {})
    kwargs.pop("num_keypoints", None)
    bb = to_plain(backbone or {})
    unknown = set(bb) - {"weights", "output_stride"}
    if unknown:
        raise ValueError(f"backbone: unknown keys {sorted(unknown)} (expected weights, output_stride)")
    if "weights" in bb:
        kwargs["backbone_weights"] = bb["weights"]
    if "output_stride" in bb:
        kwargs["output_stride"] = bb["output_stride"]
    return VectorFieldStage(num_keypoints=num_keypoints, **kwargs)


def _build_localizer(localizer) -> Localizer | None:
    """None / a mapping with ``enabled`` false → no localiser; a mapping of
    :class:`~hvnet.models.localizer.Localizer` arguments or an instance → that."""
    if localizer is None or isinstance(localizer, Localizer):
        return localizer
    if not isinstance(localizer, Mapping):
        raise ValueError(f"localizer: expected a Localizer, a mapping or None, got {type(localizer).__name__}")
    kwargs = to_plain(localizer)
    if not kwargs.pop("enabled", True):
        return None
    return Localizer(**kwargs)


def _keypoints_buffer(keypoints_3d, num_keypoints: int):
    if keypoints_3d is None:
        return None
    if isinstance(keypoints_3d, torch.Tensor):
        keypoints_3d = keypoints_3d.detach().cpu().numpy()
    arr = check_shape(as_float_array(to_plain(keypoints_3d), "keypoints_3d"), (num_keypoints, 3), "keypoints_3d")
    check_finite(arr, "keypoints_3d")
    return torch.as_tensor(arr, dtype=torch.float32)


def _check_image(image) -> None:
    if not isinstance(image, torch.Tensor) or image.ndim != 4 or image.shape[1] != 3:
        shape = tuple(image.shape) if isinstance(image, torch.Tensor) else type(image).__name__
        raise ValueError(f"image: expected a tensor of shape (B, 3, H, W), got {shape}")


#: The loss terms of stage 1 (vector field + segmentation) and of the confidence net.
_STAGE1_TERMS = ("vector_field", "proxy_voting", "segmentation")
_HEATMAP_TERMS = ("heatmap", "keypoint")


def _ransac_votes(out: dict, params: RansacParams | None = None) -> dict:
    """RANSAC voting on (detached) ``mask`` / ``vectors``, with ``scores`` and ``confidence``: the inlier ratio."""
    with torch.no_grad():
        v = ransac_voting(out["mask"].detach().float(), out["vectors"].detach().float(), params)
    return dict(v, scores=v["inlier_ratio"], confidence=v["inlier_ratio"])


class _Assembly(KeypointModel):
    """Stage-1 plumbing shared by HVNet and PVNet."""

    def _init_common(self, num_keypoints, backbone, stage1, keypoints_3d, localizer=None) -> None:
        if int(num_keypoints) < 1:
            raise ValueError(f"num_keypoints: must be ≥ 1, got {num_keypoints}")
        self.num_keypoints = int(num_keypoints)
        self.stage1 = _build_stage1(self.num_keypoints, backbone, stage1)
        self.localizer = _build_localizer(localizer)
        kp = _keypoints_buffer(keypoints_3d, self.num_keypoints)
        if kp is not None:
            self.register_buffer("keypoints_3d", kp)  # (K, 3) mm, model frame; saved in the state_dict
        else:
            self.keypoints_3d = None
        self._stage1_frozen = False

    def _apply_norm(self, norm) -> None:
        """Every part's normalisation layers as ``norm`` (:mod:`hvnet.models.norm`), after they are built."""
        self.norm = check_norm(norm, "norm")
        apply_norm(self, self.norm)

    # -- stage-wise training
    def freeze_stage1(self, frozen: bool = True):
        """Stop (``frozen=False``: restart) stage-1 training: no gradients, BatchNorm in eval mode."""
        self._stage1_frozen = bool(frozen)
        for p in self.stage1.parameters():
            p.requires_grad_(not frozen)
        self.stage1.train(self.training and not frozen)
        return self

    def unfreeze_stage1(self):
        return self.freeze_stage1(False)

    @property
    def stage1_frozen(self) -> bool:
        return self._stage1_frozen

    def train(self, mode: bool = True):
        super().train(mode)
        if self._stage1_frozen:
            self.stage1.eval()
        return self

    @property
    def output_stride(self) -> int:
        return int(self.stage1.output_stride)

    def _localizer_terms(self) -> tuple[str, ...]:
        return () if self.localizer is None else ("localizer",)

    def forward_stage1(self, image: torch.Tensor) -> dict:
        """Stage 1 only → {seg_logits, mask_prob, vectors, features} (no gradient when frozen)."""
        _check_image(image)
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self._stage1_frozen):
            return self.stage1(image)

    def forward_train(self, image: torch.Tensor) -> dict:
        """``forward(image, vote=False)``: the network outputs the losses need, no voting."""
        return self.forward(image, vote=False)

    def _localize(self, out: dict, frames: torch.Tensor | None) -> dict:
        """Add the localiser's ``loc_logits`` for ``frames`` (whole frames at its input size)."""
        if frames is not None:
            if self.localizer is None:
                raise ValueError("localize: this model has no localizer (model.localizer.enabled=false)")
            out.update(self.localizer(frames))
        return out

    @classmethod
    def from_stage1(cls, other: nn.Module, copy: bool = False, **kwargs):
        """This assembly around ``other``'s stage 1 (an HVNet, PVNet or VectorFieldStage):
        shared (same parameters) unless ``copy``; its ``keypoints_3d`` carried over.
        ``PVNet.from_stage1(hvnet)`` is the fair PVNet baseline on HVNet's backbone."""
        stage1, num_kp, kp3d = _stage1_of(other, copy)
        kwargs.setdefault("keypoints_3d", kp3d)
        kwargs.setdefault("norm", norm_of(stage1))
        loc = getattr(other, "localizer", None)
        if loc is not None and "localizer" not in kwargs:
            kwargs["localizer"] = _copy.deepcopy(loc) if copy else loc
        return cls(num_keypoints=num_kp, stage1=stage1, **kwargs)

    def _stage1_hparams(self) -> dict:
        return dict(self.stage1.config)

    def _localizer_hparams(self) -> dict | None:
        return None if self.localizer is None else self.localizer.config


class HVNet(_Assembly):
    """HVNet (the HVNet paper, §3): vector-field stage + confidence net + Hough voting.

    Args:
        num_keypoints: K (PVNet / docking ring: 9, centre last).
        backbone: ``{"weights": PATH | None, "output_stride": 8 | 16}`` (merged into stage 1).
        stage1: a :class:`VectorFieldStage`, or a mapping of its arguments.
        confidence: a :class:`ConfidenceNet`, or a mapping of its arguments
            (``in_channels`` is derived here).
        voting: keyword arguments of :func:`hvnet.voting.hough_voting`
            (``num_seeds``, ``mode``, ``candidates``, ``temperature``, …).
        keypoints_3d: (K, 3) mm model-frame keypoints, stored as a buffer (or None).
        confidence_features: also feed the stage-1 decoder features to the confidence net.
        norm: ``"batch"`` | ``"group"``: every part's normalisation layers (:mod:`hvnet.models.norm`).

    ``forward(image, vote=True)`` → dict (module docstring).
    """

    output_contract = KEYPOINTS
    field_names = ("mask", "vectors", "heatmaps")
    stages = ("joint", "stage1", "confidence")
    method_name = "hvnet"
    #: The model has a confidence net and returns ``heatmaps``.
    predicts_heatmaps: bool = True

    def __init__(
        self,
        num_keypoints: int = 9,
        backbone: Mapping | None = None,
        stage1: VectorFieldStage | Mapping | None = None,
        confidence: ConfidenceNet | Mapping | None = None,
        voting: Mapping | None = None,
        keypoints_3d=None,
        confidence_features: bool = False,
        localizer: Localizer | Mapping | None = None,
        norm: str = "batch",
    ):
        super().__init__()
        self._init_common(num_keypoints, backbone, stage1, keypoints_3d, localizer)
        self.confidence_features = bool(confidence_features)
        in_ch = 2 * self.num_keypoints + 1 + (self.stage1.feature_channels if self.confidence_features else 0)
        if isinstance(confidence, ConfidenceNet):
            if confidence.in_channels != in_ch or confidence.num_keypoints != self.num_keypoints:
                raise ValueError(
                    f"confidence: expects {confidence.in_channels} input channels / {confidence.num_keypoints} "
                    f"keypoints, the model gives {in_ch} / {self.num_keypoints}"
                )
            self.confidence = confidence
        elif confidence is None or isinstance(confidence, Mapping):
            kwargs = to_plain(confidence or {})
            kwargs.pop("num_keypoints", None)
            kwargs.pop("in_channels", None)
            self.confidence = ConfidenceNet(num_keypoints=self.num_keypoints, in_channels=in_ch, **kwargs)
        else:
            raise ValueError(f"confidence: expected a ConfidenceNet or a mapping, got {type(confidence).__name__}")
        self.voting = _voting_args(voting, "hough_voting")
        self._apply_norm(norm)

    @property
    def hparams(self) -> dict:
        return {
            "num_keypoints": self.num_keypoints,
            "stage1": self._stage1_hparams(),
            "confidence": {
                k: v for k, v in self.confidence.config.items() if k not in ("num_keypoints", "in_channels")
            },
            "voting": dict(self.voting),
            "confidence_features": self.confidence_features,
            "localizer": self._localizer_hparams(),
            "norm": self.norm,
        }

    def confidence_input(self, s1: dict) -> torch.Tensor:
        """Stage-1 output → the confidence net's (B, 2K + 1 [+ F], H, W) input."""
        parts = [unit_vectors(s1["vectors"]), s1["mask_prob"]]
        if self.confidence_features:
            parts.append(s1["features"])
        return torch.cat(parts, dim=1)

    def forward(
        self,
        image: torch.Tensor,
        vote: bool = True,
        heatmaps: bool = True,
        localize: torch.Tensor | None = None,
        *,
        stage: str = "joint",
    ) -> dict:
        """``heatmaps=False`` or ``stage="stage1"`` (implies no voting): stage 1 only, for stage-1
        training.  ``localize``: whole frames for the localiser (adds ``loc_logits``; training)."""
        heatmaps = heatmaps and self.check_stage(stage) != "stage1"
        s1 = self.forward_stage1(image)
        out = {"seg_logits": s1["seg_logits"], "mask": s1["mask_prob"], "vectors": s1["vectors"]}
        self._localize(out, localize)
        if not heatmaps:
            return out
        conf = self.confidence(self.confidence_input(s1))
        out.update(heatmaps=conf["heatmaps"], heatmap_logits=conf["heatmap_logits"])
        if vote:
            v = hough_voting(s1["mask_prob"], s1["vectors"], conf["heatmaps"], **self.voting)
            out.update(
                keypoints=v["keypoints"],
                scores=v["scores"],
                confidence=v["confidence"],
                covariance=v["covariance"],
                valid=v["valid"],
            )
        return out

    # -- the model contract (hvnet.models.contract)
    def forward_fields(self, image: torch.Tensor) -> dict:
        """The exported network: ``mask``, ``vectors``, ``heatmaps`` (stage 1 + confidence net)."""
        s1 = self.stage1(image)
        heatmaps = self.confidence(self.confidence_input(s1))["heatmaps"]
        return {"mask": s1["mask_prob"], "vectors": s1["vectors"], "heatmaps": heatmaps}

    def vote(self, out: dict, stage: str = "joint", differentiable: bool = False) -> dict:
        """The HVNet paper's Hough voting on ``mask``, ``vectors``, ``heatmaps`` (``differentiable``: its
        soft mode); in ``stage1`` (no heatmaps) RANSAC voting with the default parameters."""
        if self.check_stage(stage) == "stage1":
            return _ransac_votes(out)
        args = dict(self.voting) | ({"mode": "soft"} if differentiable else {})
        return hough_voting(out["mask"].float(), out["vectors"].float(), out["heatmaps"].float(), **args)

    def voting_name(self, stage: str = "joint") -> str:
        return "ransac" if self.check_stage(stage) == "stage1" else "hough"

    def loss_terms(self, stage: str, freeze_stage1: bool = False) -> tuple[str, ...]:
        """``stage1``: vector field + segmentation; ``confidence`` on a frozen stage 1: heatmap +
        keypoint; otherwise all four (+ ``localizer`` with a localiser)."""
        if self.check_stage(stage) == "stage1":
            return _STAGE1_TERMS + self._localizer_terms()
        if stage == "confidence" and freeze_stage1:
            return _HEATMAP_TERMS + self._localizer_terms()
        return _STAGE1_TERMS + _HEATMAP_TERMS + self._localizer_terms()

    def configure_stage(self, stage: str, freeze_stage1: bool = True) -> None:
        """``stage1``: the confidence net does not train; ``confidence``: stage 1 frozen unless
        ``freeze_stage1`` is False; ``joint``: everything trains."""
        self.check_stage(stage)
        self.freeze_stage1(stage == "confidence" and freeze_stage1)
        for p in self.confidence.parameters():
            p.requires_grad_(stage != "stage1")

    def as_vector_field_model(self, voting=None) -> PVNet:
        """PVNet's RANSAC voting on this stage 1 (shared, not copied): the fair baseline."""
        return PVNet.from_stage1(self, voting=voting)


class PVNet(_Assembly):
    """PVNet (Peng et al., CVPR 2019): vector-field stage + RANSAC voting.

    Args: ``num_keypoints``, ``backbone``, ``stage1``, ``keypoints_3d``, ``norm`` as :class:`HVNet`;
    ``voting``: fields of :class:`~hvnet.pose.RansacParams`, the parameters of
    :func:`hvnet.voting.ransac_voting` (``num_hypotheses``, ``inlier_threshold``, ``seed``,
    ``max_rounds``, …; checked here).  ``voting`` reads back the given fields as a plain
    dict (``hparams``: checkpoints hold what was given); ``ransac_params`` is the
    :class:`~hvnet.pose.RansacParams` the voting runs with (defaults filled in).
    """

    output_contract = VECTOR_FIELD
    field_names = ("mask", "vectors")
    stages = ("joint", "stage1")
    method_name = "pvnet"
    #: No confidence net, no ``heatmaps``: stage 1 and RANSAC voting only.
    predicts_heatmaps: bool = False

    def __init__(
        self,
        num_keypoints: int = 9,
        backbone: Mapping | None = None,
        stage1: VectorFieldStage | Mapping | None = None,
        voting: Mapping | None = None,
        keypoints_3d=None,
        localizer: Localizer | Mapping | None = None,
        norm: str = "batch",
    ):
        super().__init__()
        self._init_common(num_keypoints, backbone, stage1, keypoints_3d, localizer)
        self.voting = voting
        self._apply_norm(norm)

    @property
    def voting(self) -> dict:
        """The given RANSAC voting fields (a copy; assign to change them)."""
        return dict(self._voting)

    @voting.setter
    def voting(self, value) -> None:
        args = _voting_args(value, "ransac_voting")
        self.ransac_params = RansacParams.from_mapping(args)
        self._voting = args

    @property
    def hparams(self) -> dict:
        return {
            "num_keypoints": self.num_keypoints,
            "stage1": self._stage1_hparams(),
            "voting": dict(self._voting),
            "localizer": self._localizer_hparams(),
            "norm": self.norm,
        }

    def forward(
        self, image: torch.Tensor, vote: bool = True, localize: torch.Tensor | None = None, *, stage: str = "joint"
    ) -> dict:
        """``stage``: any of ``stages`` (the same outputs: PVNet trains stage 1 only)."""
        self.check_stage(stage)
        s1 = self.forward_stage1(image)
        out = {"seg_logits": s1["seg_logits"], "mask": s1["mask_prob"], "vectors": s1["vectors"]}
        self._localize(out, localize)
        if vote:
            with torch.no_grad():
                v = ransac_voting(s1["mask_prob"].detach(), s1["vectors"].detach(), self.ransac_params)
            out.update(
                keypoints=v["keypoints"],
                scores=v["inlier_ratio"],
                confidence=v["inlier_ratio"],
                covariance=v["covariance"],
                valid=v["valid"],
            )
        return out

    # -- the model contract (hvnet.models.contract)
    def forward_fields(self, image: torch.Tensor) -> dict:
        """The exported network: ``mask`` and ``vectors`` (stage 1)."""
        s1 = self.stage1(image)
        return {"mask": s1["mask_prob"], "vectors": s1["vectors"]}

    def vote(self, out: dict, stage: str = "joint", differentiable: bool = False) -> dict:
        """RANSAC voting with ``ransac_params`` (never differentiable: it runs without gradient)."""
        self.check_stage(stage)
        return _ransac_votes(out, self.ransac_params)

    def check_stage(self, stage: str) -> str:
        if stage == "confidence":
            raise ValueError("stage: 'confidence' needs model=hvnet (PVNet has no confidence net)")
        return super().check_stage(stage)

    def loss_terms(self, stage: str, freeze_stage1: bool = False) -> tuple[str, ...]:
        """Vector field + segmentation (+ ``localizer`` with a localiser), in every stage."""
        self.check_stage(stage)
        return _STAGE1_TERMS + self._localizer_terms()

    def configure_stage(self, stage: str, freeze_stage1: bool = True) -> None:
        """Every stage trains stage 1 (and the localiser)."""
        self.check_stage(stage)
        self.freeze_stage1(False)

    def as_vector_field_model(self, voting=None) -> PVNet:
        """Itself (``voting`` None), else a PVNet on the same stage 1 with these RANSAC fields."""
        return self if voting is None else PVNet.from_stage1(self, voting=voting)


def _stage1_of(other: nn.Module, copy: bool):
    if isinstance(other, VectorFieldStage):
        stage1, kp3d = other, None
    elif isinstance(other, _Assembly):
        stage1, kp3d = other.stage1, other.keypoints_3d
    else:
        raise ValueError(f"other: expected an HVNet, PVNet or VectorFieldStage, got {type(other).__name__}")
    if copy:
        stage1 = _copy.deepcopy(stage1)
    return stage1, stage1.num_keypoints, (None if kp3d is None else kp3d.detach().clone())
