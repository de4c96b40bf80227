"""The output folder of every Hydra command, checked before Hydra writes into it.

Hydra creates the run folder (``hydra.run.dir``; ``hydra.sweep.dir`` with ``-m``) and writes
``.hydra/`` and the log there before the command starts, so a read-only disk or a folder
without permission would end in Hydra's traceback.  :class:`OutputFolderCheck` is the Hydra
callback every command's config names (``hydra.callbacks.output_folder``): at the start of the
run it creates that folder and tries a file in it (:func:`hvnet.common.io.make_writable_dir`);
when it cannot, it stops the command with :class:`OutputFolderRefused`, which
:func:`hvnet.cli.run_hydra` reports as one line and exit code 2.
"""

from __future__ import annotations

from hydra.experimental.callback import Callback
from omegaconf import OmegaConf

from hvnet.common.io import make_writable_dir

__all__ = ["OutputFolderCheck", "OutputFolderRefused"]


class OutputFolderRefused(BaseException):
    """The run's folder cannot be written; ``args[0]``: the ``ValueError`` naming it.

    A ``BaseException``, so that it passes Hydra's error report (which catches ``Exception``
    and prints a traceback) and reaches :func:`hvnet.cli.run_hydra`."""


def _check(config, key: str) -> None:
    try:
        path = OmegaConf.select(config, key)
    except Exception:  # noqa: BLE001 - an unresolvable folder: Hydra reports it as it does
        return
    if path in (None, ""):
        return
    try:
        make_writable_dir(str(path), key)
    except ValueError as exc:
        raise OutputFolderRefused(exc) from None


class OutputFolderCheck(Callback):
    """Hydra callback: ``hydra.run.dir`` (a run) or ``hydra.sweep.dir`` (``-m``) created and
    writable before Hydra uses it, else :class:`OutputFolderRefused`."""

    def on_run_start(self, config, **kwargs) -> None:
        _check(config, "hydra.run.dir")

    def on_multirun_start(self, config, **kwargs) -> None:
        _check(config, "hydra.sweep.dir")
