"""hvnet synth on mesh files: units, and the up-front refusal of an object whose size is
implausible for the camera distance (the message names the file and the unit that fits)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hvnet.cli import main
from hvnet.data.synth.config import synth_config
from hvnet.data.synth.scenes import synthesize

SMALL = ["width=160", "height=120", "progress=false", "workers=1", "num_images=1", "distractors.count=[0,0]"]


def _cube_obj(path, edge):
    """An axis-aligned cube ``edge`` units wide, written by trimesh as OBJ."""
    import trimesh

    trimesh.creation.box((edge, edge, edge)).export(str(path))
    return path


def _cfg(tmp_path, *overrides):
    return synth_config([f"out_dir={tmp_path / 'd'}", *SMALL, *overrides])


def test_a_cube_in_metres_read_as_mm_is_refused_before_rendering(tmp_path):
    mesh = _cube_obj(tmp_path / "cube.obj", 0.1)
    with pytest.raises(ValueError) as err:
        synthesize(_cfg(tmp_path, f"object={mesh}"))
    msg = str(err.value)
    assert msg.startswith(f"the mesh {mesh} is 0.1732 mm across with units=mm: smaller than 1 mm")
    assert "if it is stored in metres pass units=m" in msg
    assert not (tmp_path / "d").exists()  # refused before anything was written


def test_the_same_cube_with_units_m_renders_at_its_size_in_mm(tmp_path):
    mesh = _cube_obj(tmp_path / "cube.obj", 0.1)
    summary = synthesize(_cfg(tmp_path, f"object={mesh}", "units=m"))
    info = json.loads((tmp_path / "d" / "models" / "models_info.json").read_text())
    assert info["1"]["diameter"] == pytest.approx(100.0 * math.sqrt(3), rel=1e-6)
    assert info["1"]["size_x"] == pytest.approx(100.0, rel=1e-6)
    assert summary["visib_fract_mean"] > 0


def test_a_mm_mesh_given_units_m_is_refused_naming_mm(tmp_path):
    mesh = _cube_obj(tmp_path / "cube.obj", 100.0)
    with pytest.raises(ValueError, match=r"173205 mm across with units=m: beyond the renderer's far plane") as err:
        synthesize(_cfg(tmp_path, f"object={mesh}", "units=m"))
    assert "if it is stored in millimetres pass units=mm" in str(err.value)


def test_a_fixed_distance_that_leaves_a_few_pixels_names_the_unit_that_fits(tmp_path):
    mesh = _cube_obj(tmp_path / "cube.obj", 20.0)  # 34.6 mm: < 1 px at 5–6 m with f ≈ 143 px
    with pytest.raises(ValueError, match=r"px across at the far distance 6000 mm") as err:
        synthesize(_cfg(tmp_path, f"object={mesh}", "poses.distance_mm=[5000,6000]"))
    assert "if it is stored in centimetres pass units=cm" in str(err.value)


def test_units_choices_and_the_cli_line(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"units: expected one of mm \| cm \| m \| inch, got 'ft'"):
        _cfg(tmp_path, "units=ft")
    mesh = _cube_obj(tmp_path / "cube.obj", 0.1)
    rc = main(["synth", f"object={mesh}", f"out_dir={tmp_path / 'd'}", *SMALL, f"hydra.run.dir={tmp_path / 'r'}"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 2 and err.startswith(f"hvnet synth: the mesh {mesh} is 0.1732 mm across") and "units=m" in err
    assert err.count("hvnet synth:") == 1


def test_no_visible_object_message_has_no_command_prefix(tmp_path):
    """The command's prefix is the CLI's (one ``hvnet synth:``), not the library message's."""
    poses = [{"R_m2c": np.eye(3).ravel().tolist(), "t_m2c": [9000.0, 0.0, 1000.0]}]  # far to the side
    (tmp_path / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(ValueError, match=r"^no object is visible in any of the 1 images"):
        synthesize(_cfg(tmp_path, f"poses.file={tmp_path / 'poses.json'}"))
