"""The one tiny self-made dataset: ``debug=smoke`` runs, export's synthetic parity images, and the tests.

:func:`make_smoke_dataset` renders a small BOP dataset with :func:`hvnet.data.synth.scenes.synthesize`
from the packaged ``configs/synth.yaml`` (through :func:`hvnet.data.synth.config.synth_config`,
the path ``hvnet synth`` takes too) with one camera rule: LINEMOD's camera
(``configs/synth.yaml`` ``camera``) scaled to the requested image size, as ``hvnet synth``
does when only ``width`` / ``height`` are given.
"""

from __future__ import annotations

from pathlib import Path

from hvnet.common.checks import check_int
from hvnet.common.config import override_value
from hvnet.data.synth.config import synth_config
from hvnet.data.synth.scenes import synthesize

__all__ = ["make_smoke_dataset"]


def make_smoke_dataset(
    out_dir,
    object: str = "docking_ring",
    num_images: int = 8,
    width: int = 128,
    height: int = 96,
    seed: int = 0,
    sequence: bool = False,
    split: str = "test",
    distractors: bool = False,
    overrides=(),
) -> Path:
    """A tiny ``hvnet synth`` BOP dataset in ``out_dir``; returns ``out_dir``.

    object: ``docking_ring`` | ``shore_plug`` | a PLY path.  sequence: the HVNet paper's
    translation sequence of ``num_images`` positions instead of random views.
    distractors: keep the packaged distractor objects and occluders (off: only the object).
    overrides: more ``configs/synth.yaml`` overrides (``key=value``).
    """
    n = check_int(num_images, "num_images", 1)
    w, h = check_int(width, "width", 16), check_int(height, "height", 16)
    ov = [
        f"object={override_value(str(object))}",
        f"out_dir={override_value(Path(out_dir))}",
        f"split={override_value(str(split))}",
        f"width={w}",
        f"height={h}",
        "progress=false",
        "workers=1",
        f"seed={check_int(seed, 'seed', 0)}",
        f"num_images={n}",
        f"sequence={override_value(bool(sequence))}",
        f"sequence_cfg.steps={n}",
    ]
    if not distractors:
        ov += ["distractors.count=[0,0]", "distractors.occluder_prob=0.0"]
    synthesize(synth_config(ov + [str(o) for o in overrides]))
    return Path(out_dir)
