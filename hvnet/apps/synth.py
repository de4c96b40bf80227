"""``hvnet synth``: the Hydra adapter of :func:`hvnet.data.synth.scenes.synthesize`.

The composed ``configs/synth.yaml`` (command-line overrides applied, ``out_dir``'s
``${hydra:…}`` resolved) becomes a :class:`~hvnet.data.synth.config.SynthConfig`
(unknown or missing keys are errors naming them); the library writes the dataset and
this prints a one-line summary (what became of ``out_dir``: a new dataset, a scene added or
replaced, images appended, or nothing for an identical rerun; :mod:`hvnet.data.synth.output`).
"""

from __future__ import annotations

from omegaconf import OmegaConf

from hvnet.data.synth.config import SynthConfig
from hvnet.data.synth.scenes import synthesize

__all__ = ["run_synth"]


def run_synth(cfg) -> dict:
    """`hvnet synth` entry point (Hydra): render the dataset ``cfg`` describes; returns the summary."""
    summary = synthesize(SynthConfig.from_mapping(OmegaConf.to_container(cfg, resolve=True)))
    first, last = summary["im_ids"]
    done = {
        "new": "a new dataset",
        "add": "a new scene of the dataset",
        "replace": "its scene replaced",
        "append": f"appended as images {first}…{last}",
        "unchanged": "unchanged: the scene holds this run's images already",
    }
    print(
        f"hvnet synth: {summary['num_images']} images of {list(summary['objects'].values())} → {summary['scene_dir']}"
        f" ({done[summary['mode']]}; mean visib_fract {summary['visib_fract_mean']:.2f}, depth_scale "
        f"{summary['depth_scale']:g} mm); preview {summary['preview']}"
    )
    return summary
