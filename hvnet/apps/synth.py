"""``hvnet synth``: the Hydra adapter of :func:`hvnet.data.synth.synthesize`.

The composed ``configs/synth.yaml`` (command-line overrides applied, ``out_dir``'s
``${hydra:…}`` resolved) becomes a :class:`~hvnet.data.synth_config.SynthConfig`
(unknown or missing keys are errors naming them); the library writes the dataset and
this prints a one-line summary.
"""

from __future__ import annotations

from omegaconf import OmegaConf

from hvnet.data.synth import synthesize
from hvnet.data.synth_config import SynthConfig

__all__ = ["run_synth"]


def run_synth(cfg) -> dict:
    """`hvnet synth` entry point (Hydra): render the dataset ``cfg`` describes; returns the summary."""
    summary = synthesize(SynthConfig.from_mapping(OmegaConf.to_container(cfg, resolve=True)))
    print(f"hvnet synth: {summary['num_images']} images of {list(summary['objects'].values())} → {summary['out_dir']}"
          f" (mean visib_fract {summary['visib_fract_mean']:.2f}); preview {summary['preview']}")
    return summary
