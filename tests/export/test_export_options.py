"""`hvnet export`'s config → typed options: every key read from configs/export.yaml, one default per setting."""

import pytest

from hvnet.apps.export import export_options
from hvnet.common.config import load_config
from hvnet.common.plain import to_plain
from hvnet.export import GraphOptions, Int8Options, ParityOptions


def _config(*overrides):
    return to_plain(load_config("export", ["ckpt=a.pt", "output=m.onnx", *overrides]))


def test_export_options_read_every_key():
    graph, parity, int8 = export_options(
        _config("opset=19", "parity.num_images=3", "int8.num_calibration=5", "threads=2")
    )
    assert graph.opset == 19 and parity.num_images == 3 and int8.num_calibration == 5 and parity.threads == 2
    c = _config()
    del c["parity"]["atol_px"]
    with pytest.raises(KeyError, match="atol_px"):
        export_options(c)


def test_library_defaults_are_the_yaml_defaults():
    """The options' keyword defaults (for library calls) are configs/export.yaml's values, never a second set."""
    assert export_options(_config()) == (GraphOptions(), ParityOptions(), Int8Options())
