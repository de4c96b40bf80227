"""The model contract: what the engine, checkpoints, export, eval and the benchmarks know of a network.

They never ask a network's name (docs/ARCHITECTURE.md §2.4): a network subclasses
:class:`KeypointModel` — :class:`~hvnet.models.HVNet` and :class:`~hvnet.models.PVNet` do, and so
may one that lives outside this package (a checkpoint stores its import path, ``_target_``) — and
declares

* ``output_contract``: :data:`~hvnet.pose.KEYPOINTS` (it votes itself; its exported graph returns
  :data:`~hvnet.pose.VOTE_OUTPUTS`, then its fields) or :data:`~hvnet.pose.VECTOR_FIELD` (its graph
  returns ``mask`` and ``vectors``; the consumer runs RANSAC voting with ``voting``, the fields of
  :class:`~hvnet.pose.RansacParams`), :mod:`hvnet.pose.contract`;
* ``field_names``: the network outputs its graph returns (after the votes of a keypoints network),
  ``mask`` (B, 1, H, W) first; a vector-field network's are ``("mask", "vectors")``;
* ``stages``: the names ``stage=`` may take for it, and :meth:`loss_terms`: the loss terms the
  training loop computes for it in a stage (names of ``hvnet.engine.settings.LOSS_TERMS``:
  ``vector_field`` from ``vectors``, ``segmentation`` from ``seg_logits``, ``heatmap`` from
  ``heatmaps``, ``keypoint`` on :meth:`vote`'s differentiable keypoints, ``localizer`` from
  ``loc_logits``);
* ``method_name``: its name in ``hvnet eval``'s tables (default: the class name in lower case);
* ``output_stride``: its input's height and width are padded to a multiple of it (the runtime's
  smallest image is twice that);

and implements

* ``forward(image, vote=True, *, stage="joint", localize=None) -> dict``: ``image`` (B, 3, H, W)
  normalised; ``vote=True``: at least ``keypoints`` (B, K, 2), ``confidence`` (B, K),
  ``covariance`` (B, K, 2, 2), ``valid`` (B, K) and ``mask`` (what ``hvnet eval`` reads);
  ``vote=False``: the outputs its loss terms need in ``stage``; ``localize``: whole frames for its
  ``localizer`` (adds ``loc_logits``);
* :meth:`forward_fields` (``field_names`` → tensors: the exported network, traceable) and
  :meth:`vote` (the votes from those fields or from ``forward(vote=False)``'s outputs; traceable
  for a keypoints network, whose graph ends with it);
* ``hparams``: its constructor's keyword arguments as plain data (``cls(**hparams,
  keypoints_3d=…)`` rebuilds it);
* the attributes ``num_keypoints``, ``keypoints_3d`` ((K, 3) mm buffer, or None), ``voting`` (a
  plain dict of its voting's arguments) and ``localizer`` (the zoom-in pass 1, or None; read with
  ``getattr(model, "localizer", None)``).

The exported graph holds the network's child modules and calls :meth:`forward_fields` and
:meth:`vote`; what those use must live in the child modules (or be plain attributes).

This class gives the defaults: every parameter trains in every stage (:meth:`configure_stage`),
:meth:`check_stage`, :meth:`voting_name`, and :meth:`as_vector_field_model` (a vector-field network
is its own; a keypoints network has none unless it says how: HVNet's is PVNet on its stage 1).
"""

from __future__ import annotations

from torch import nn

from hvnet.pose.contract import KEYPOINTS, OUTPUT_CONTRACTS, VECTOR_FIELD

__all__ = ["KeypointModel"]


class KeypointModel(nn.Module):
    """The base of every network the engine, checkpoints, export and eval handle (module docstring)."""

    output_contract: str = KEYPOINTS
    field_names: tuple[str, ...] = ("mask", "vectors")
    stages: tuple[str, ...] = ("joint",)
    method_name: str = ""
    output_stride: int = 1

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.output_contract not in OUTPUT_CONTRACTS:
            raise TypeError(
                f"{cls.__name__}.output_contract: expected one of {list(OUTPUT_CONTRACTS)}, got {cls.output_contract!r}"
            )
        if "method_name" not in cls.__dict__:
            cls.method_name = cls.__name__.lower()

    # -- what a subclass implements
    @property
    def hparams(self) -> dict:
        raise NotImplementedError(f"{type(self).__name__}: hparams (its constructor's arguments) is not implemented")

    def forward_fields(self, image):
        """``image`` (B, 3, H, W) normalised → ``{name: tensor}`` for every one of ``field_names``."""
        raise NotImplementedError(f"{type(self).__name__}: forward_fields is not implemented")

    def vote(self, out: dict, stage: str = "joint", differentiable: bool = False) -> dict:
        """Keypoints from network outputs ``out`` (:meth:`forward_fields`' or ``forward(vote=False)``'s):
        ``keypoints`` (B, K, 2) px, ``scores`` and ``confidence`` (B, K), ``covariance`` (B, K, 2, 2) px²,
        ``valid`` (B, K) bool.  differentiable: keep the graph to the outputs (a keypoint loss)."""
        raise NotImplementedError(f"{type(self).__name__}: vote is not implemented")

    def loss_terms(self, stage: str, freeze_stage1: bool = False) -> tuple[str, ...]:
        """The loss terms trained in ``stage`` (freeze_stage1: the run's ``trainer.freeze_stage1``)."""
        raise NotImplementedError(f"{type(self).__name__}: loss_terms is not implemented")

    # -- defaults
    def check_stage(self, stage: str) -> str:
        """``stage`` if it is one of ``stages``; ``ValueError`` naming it otherwise."""
        if stage not in self.stages:
            raise ValueError(f"stage: {type(self).__name__} trains in {list(self.stages)}, got {stage!r}")
        return stage

    def configure_stage(self, stage: str, freeze_stage1: bool = True) -> None:
        """Set which parameters train in ``stage`` (here: every one)."""
        self.check_stage(stage)
        for p in self.parameters():
            p.requires_grad_(True)

    def voting_name(self, stage: str = "joint") -> str:
        """What :meth:`vote` runs in ``stage`` (the validation's ``voting`` entry)."""
        return "ransac" if self.output_contract == VECTOR_FIELD else self.method_name

    def as_vector_field_model(self, voting=None) -> KeypointModel:
        """The vector-field network on the same parameters (``hvnet eval``'s RANSAC baseline on the
        same stage 1, ``hvnet export variant=vector_field``); voting: its RANSAC voting fields (None:
        the defaults).  A vector-field network is its own (with ``voting`` None)."""
        if self.output_contract == VECTOR_FIELD and voting is None:
            return self
        raise ValueError(
            f"{type(self).__name__} ({self.output_contract!r}) has no vector-field form "
            "(it does not define as_vector_field_model)"
        )
