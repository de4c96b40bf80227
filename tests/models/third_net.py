"""A third keypoint network, outside the package: proof that the model contract is all hvnet needs.

:class:`TinyKeypointNet` is three convolutions → segmentation logits + a vector field, and its own
voting: each keypoint is the least-squares intersection of the lines its object pixels point
along (every pixel ``p`` with unit vector ``v`` says the keypoint ``x`` lies on ``p + s·v``;
``x = A⁻¹ b`` with ``A = Σ w (I − v vᵀ)``, ``b = Σ w (I − v vᵀ) p``, ``w`` the mask probability of the
pixels above ``mask_threshold``), covariance ``A⁻¹`` px² (one px² of line noise per pixel).
It outputs keypoints (``output_contract = "keypoints"``: the exported graph votes), trains
in one stage with the vector-field and segmentation terms, and has no vector-field form.
Its checkpoint's ``_target_`` is this module's path (``third_net.TinyKeypointNet``).
"""

from __future__ import annotations

import torch
from torch import nn

from hvnet.models import KeypointModel
from hvnet.pose import KEYPOINTS

#: Fewer object pixels than this: no keypoint (``valid`` False).
MIN_PIXELS = 4.0


class TinyKeypointNet(KeypointModel):
    output_contract = KEYPOINTS
    field_names = ("mask", "vectors")
    stages = ("joint",)
    method_name = "tiny"
    output_stride = 1

    def __init__(self, num_keypoints: int = 9, channels: int = 8, mask_threshold: float = 0.5, keypoints_3d=None):
        super().__init__()
        self.num_keypoints, self.channels = int(num_keypoints), int(channels)
        self.voting = {"mask_threshold": float(mask_threshold)}
        self.body = nn.Sequential(
            nn.Conv2d(3, channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, channels, 3, padding=2, dilation=2),
            nn.ReLU(),
        )
        self.head = nn.Conv2d(channels, 1 + 2 * self.num_keypoints, 1)
        if keypoints_3d is None:
            self.keypoints_3d = None
        else:
            self.register_buffer("keypoints_3d", torch.as_tensor(keypoints_3d, dtype=torch.float32).reshape(-1, 3))

    @property
    def hparams(self) -> dict:
        return {
            "num_keypoints": self.num_keypoints,
            "channels": self.channels,
            "mask_threshold": self.voting["mask_threshold"],
        }

    def _outputs(self, image: torch.Tensor) -> dict:
        y = self.head(self.body(image))
        return {"seg_logits": y[:, :1], "mask": torch.sigmoid(y[:, :1]), "vectors": y[:, 1:]}

    def forward(self, image, vote: bool = True, *, stage: str = "joint", localize=None) -> dict:
        self.check_stage(stage)
        if localize is not None:
            raise ValueError("localize: TinyKeypointNet has no localizer")
        out = self._outputs(image)
        if vote:
            out.update(self.vote(out, stage))
        return out

    def forward_fields(self, image) -> dict:
        out = self._outputs(image)
        return {"mask": out["mask"], "vectors": out["vectors"]}

    def loss_terms(self, stage: str, freeze_stage1: bool = False) -> tuple[str, ...]:
        self.check_stage(stage)
        return ("vector_field", "segmentation")

    def vote(self, out: dict, stage: str = "joint", differentiable: bool = False) -> dict:
        """Least-squares intersection of the object pixels' lines (module docstring)."""
        self.check_stage(stage)
        mask, vec = out["mask"].float(), out["vectors"].float()
        B, _, H, W = mask.shape
        K = vec.shape[1] // 2
        v = vec.reshape(B, K, 2, H, W)
        v = v / (torch.linalg.vector_norm(v, dim=2, keepdim=True) + 1e-6)
        vx, vy = v[:, :, 0], v[:, :, 1]  # (B, K, H, W)
        w = torch.where(mask > self.voting["mask_threshold"], mask, torch.zeros_like(mask))  # (B, 1, H, W)
        ys = torch.arange(H, dtype=torch.float32, device=mask.device).view(1, 1, H, 1)
        xs = torch.arange(W, dtype=torch.float32, device=mask.device).view(1, 1, 1, W)
        a11, a12, a22 = w * (1.0 - vx * vx), -w * vx * vy, w * (1.0 - vy * vy)
        b1 = (a11 * xs + a12 * ys).sum((2, 3))
        b2 = (a12 * xs + a22 * ys).sum((2, 3))
        a11, a12, a22 = a11.sum((2, 3)), a12.sum((2, 3)), a22.sum((2, 3))  # (B, K)
        det = a11 * a22 - a12 * a12
        n = w.sum((2, 3)).expand(B, K)  # (B, K) summed weight
        valid = (n >= MIN_PIXELS) & (det > 1e-3 * n * n)
        det_safe = torch.where(valid, det, torch.ones_like(det))
        kx = torch.where(valid, (a22 * b1 - a12 * b2) / det_safe, torch.zeros_like(det))
        ky = torch.where(valid, (a11 * b2 - a12 * b1) / det_safe, torch.zeros_like(det))
        inv = torch.stack([torch.stack([a22, -a12], -1), torch.stack([-a12, a11], -1)], -2) / det_safe[..., None, None]
        eye = torch.eye(2, device=mask.device).expand(B, K, 2, 2)
        cov = torch.where(valid[..., None, None], inv, 1e6 * eye)
        conf = torch.where(valid, n / (n + 10.0), torch.zeros_like(n))
        keypoints = torch.stack([kx, ky], -1)
        res = {"keypoints": keypoints, "scores": conf, "confidence": conf, "covariance": cov, "valid": valid}
        return res if differentiable else {k: t.detach() for k, t in res.items()}
