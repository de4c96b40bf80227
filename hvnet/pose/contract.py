"""The output contracts of a keypoint network: what its exported graph returns and who votes.

A network declares one (``output_contract``, :class:`hvnet.models.KeypointModel`); export,
the ONNX metadata (``variant``) and the onboard runtime read it, never the network's name:

* :data:`KEYPOINTS` (``"keypoints"``): the network votes itself, inside its graph, and returns
  :data:`VOTE_OUTPUTS` — ``keypoints`` (B, K, 2) px, ``scores`` (B, K), ``confidence`` (B, K) in
  [0, 1], ``covariance`` (B, K, 2, 2) px², ``valid`` (B, K) bool — then its fields, ``mask``
  (B, 1, H, W) among them (HVNet: Hough voting on its heatmaps);
* :data:`VECTOR_FIELD` (``"vector_field"``): the graph returns ``mask`` (B, 1, H, W) and
  ``vectors`` (B, 2K, H, W) (docs/ARCHITECTURE.md §1) and the consumer runs RANSAC voting with the
  :class:`~hvnet.pose.RansacParams` of the metadata's ``voting`` (PVNet).

:data:`LEGACY_NAMES`: the names files and options used before (``"hvnet"``, ``"pvnet"``), still read.
"""

from __future__ import annotations

__all__ = [
    "KEYPOINTS",
    "VECTOR_FIELD",
    "OUTPUT_CONTRACTS",
    "VOTE_OUTPUTS",
    "REQUIRED_OUTPUTS",
    "LEGACY_NAMES",
    "output_contract",
]

KEYPOINTS = "keypoints"
VECTOR_FIELD = "vector_field"
OUTPUT_CONTRACTS = (KEYPOINTS, VECTOR_FIELD)
#: What a keypoints graph's voting returns, in this order, before its fields.
VOTE_OUTPUTS = ("keypoints", "scores", "confidence", "covariance", "valid")
#: The graph outputs a consumer of each contract reads.
REQUIRED_OUTPUTS = {
    KEYPOINTS: ("keypoints", "confidence", "covariance", "valid", "mask"),
    VECTOR_FIELD: ("mask", "vectors"),
}
#: Older names of the contracts (the ONNX metadata's ``variant``, ``hvnet export variant=``).
LEGACY_NAMES = {"hvnet": KEYPOINTS, "pvnet": VECTOR_FIELD}


def output_contract(name, where: str = "variant") -> str:
    """``name`` as one of :data:`OUTPUT_CONTRACTS` (an older name of :data:`LEGACY_NAMES`, in any
    case, is mapped); ``ValueError`` naming ``where`` otherwise."""
    if isinstance(name, str):
        if name in OUTPUT_CONTRACTS:
            return name
        if name.lower() in LEGACY_NAMES:
            return LEGACY_NAMES[name.lower()]
    raise ValueError(
        f"{where}: expected one of {list(OUTPUT_CONTRACTS)} (or the older {sorted(LEGACY_NAMES)}), got {name!r}"
    )
