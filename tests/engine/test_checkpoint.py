"""Checkpoints: self-describing, atomic, weights_only (a pickled object is refused)."""

from __future__ import annotations

import errno
import os
import pickle
import re
import shutil

import numpy as np
import pytest
import torch

from hvnet.checkpoint import (
    CheckpointError,
    build_model,
    load_checkpoint,
    object_from_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from hvnet.common.io import NoSpaceError
from hvnet.models import HVNet, PVNet
from hvnet.pose import ObjectInfo

TINY = dict(stage1={"decoder_channels": [16, 16, 8, 8], "fc_dim": 32}, confidence={"channels": [8, 8, 8, 8]})


def tiny_hvnet(seed=0):
    torch.manual_seed(seed)
    kp = np.random.default_rng(seed).normal(size=(9, 3)) * 50
    return HVNet(num_keypoints=9, keypoints_3d=kp, **TINY).eval()


def obj_of(model, obj_id=8, diameter_mm=261.5, **kw):
    """The ObjectInfo a checkpoint of ``model`` records (its own keypoints)."""
    return ObjectInfo(
        obj_id=obj_id,
        name=kw.pop("name", ""),
        diameter_mm=diameter_mm,
        symmetric=kw.pop("symmetric", False),
        keypoints_3d=model.keypoints_3d.double().numpy(),
        **kw,
    )


def test_round_trip_rebuilds_the_same_network(tmp_path):
    m = tiny_hvnet()
    opt = torch.optim.Adam(m.parameters())
    path = save_checkpoint(
        tmp_path / "c" / "a.pt",
        m,
        obj=obj_of(m),
        input_size=(64, 96),
        optimizer=opt,
        epoch=3,
        global_step=12,
        metrics={"x": np.float32(1.5)},
    )
    c = load_checkpoint(path)
    assert c["object"] == {"obj_id": 8, "name": "obj_000008", "diameter_mm": 261.5, "symmetric": False}
    assert c["input"]["height"] == 64 and c["input"]["width"] == 96 and len(c["input"]["normalize"]["mean"]) == 3
    assert c["epoch"] == 3 and c["global_step"] == 12 and c["metrics"] == {"x": 1.5}
    np.testing.assert_allclose(np.array(c["keypoints_3d"]), m.keypoints_3d.double().numpy())
    o = object_from_checkpoint(c)  # the one object type, back from the file
    assert (o.obj_id, o.name, o.diameter_mm, o.symmetric) == (8, "obj_000008", 261.5, False)
    np.testing.assert_allclose(o.keypoints_3d, m.keypoints_3d.double().numpy())
    assert o.model_points is None
    m2 = build_model(c)
    x = torch.randn(2, 3, 64, 96)
    with torch.no_grad():
        a, b = m(x), m2(x)
    for k in ("heatmaps", "vectors", "mask", "keypoints"):
        assert torch.equal(a[k], b[k]), k
    pv = build_model(c, "PVNet")  # the fair baseline: same stage-1 weights
    assert isinstance(pv, PVNet)
    for (ka, va), (kb, vb) in zip(m.stage1.state_dict().items(), pv.stage1.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    assert not list(tmp_path.glob("c/.a.pt.*"))  # no temp file left behind


class _Payload:
    def __reduce__(self):  # what a malicious file would do on unpickling
        return (print, ("pwned",))


def test_a_checkpoint_carrying_a_pickled_object_is_refused(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"format": "hvnet-checkpoint", "payload": _Payload()}, path)
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(path)
    assert "pwned" not in capsys.readouterr().out  # nothing was executed
    other = tmp_path / "other.pt"
    torch.save({"state_dict": {}}, other)
    with pytest.raises(CheckpointError, match="not an hvnet checkpoint"):
        load_checkpoint(other)
    bad = tmp_path / "trunc.pt"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_checkpoint(bad)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")
    assert pickle  # (module used by torch's refusal path)


def test_pvnet_checkpoint_cannot_make_an_hvnet(tmp_path):
    pv = PVNet.from_stage1(tiny_hvnet())
    c = load_checkpoint(save_checkpoint(tmp_path / "p.pt", pv, obj=obj_of(pv, 1, 10.0), input_size=(8, 8)))
    assert isinstance(build_model(c), PVNet)
    with pytest.raises(ValueError, match="no confidence net"):
        build_model(c, "HVNet")


def test_model_without_keypoints_and_non_data_values_are_rejected(tmp_path):
    m = HVNet(num_keypoints=9, **TINY)
    obj = obj_of(tiny_hvnet(), 1, 1.0)
    with pytest.raises(ValueError, match="keypoints_3d"):
        save_checkpoint(tmp_path / "a.pt", m, obj=obj, input_size=(8, 8))
    with pytest.raises(TypeError, match="not checkpoint data"):
        save_checkpoint(tmp_path / "a.pt", tiny_hvnet(), obj=obj, input_size=(8, 8), metrics={"f": object()})
    with pytest.raises(ValueError, match="obj: expected an hvnet.pose.ObjectInfo"):
        save_checkpoint(tmp_path / "a.pt", tiny_hvnet(), obj={"obj_id": 1, "diameter_mm": 1.0}, input_size=(8, 8))
    with pytest.raises(ValueError, match="obj.keypoints_3d"):  # another keypoint set than the network's
        save_checkpoint(tmp_path / "a.pt", tiny_hvnet(), obj=obj.with_keypoints(np.zeros((9, 3))), input_size=(8, 8))
    assert not (tmp_path / "a.pt").exists()


def test_rng_state_round_trip():
    import random

    s = rng_state()
    a = (torch.rand(3), np.random.rand(3), random.random())
    set_rng_state(s)
    b = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(a[0], b[0]) and np.array_equal(a[1], b[1]) and a[2] == b[2]


def test_camera_size_is_stored_and_older_checkpoints_load_without_it(tmp_path):
    """``camera_size``: the (H, W) px of the images the training camera belongs to (the export's
    ``camera_size``); None without a camera; a file written before it existed still loads."""
    m = tiny_hvnet()
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    c = load_checkpoint(
        save_checkpoint(tmp_path / "a.pt", m, obj=obj_of(m), input_size=(64, 64), camera_K=K, camera_size=(480, 640))
    )
    assert c["camera_size"] == [480, 640] and c["input"]["height"] == 64
    c = load_checkpoint(
        save_checkpoint(
            tmp_path / "b.pt", m, obj=obj_of(m), input_size=(64, 64), camera_K=K, camera_size=np.array([480, 640])
        )
    )
    assert c["camera_size"] == [480, 640] and all(type(v) is int for v in c["camera_size"])
    c = load_checkpoint(save_checkpoint(tmp_path / "c.pt", m, obj=obj_of(m), input_size=(64, 64)))
    assert c["camera_size"] is None  # no camera, no size (also when one is given)
    c = load_checkpoint(save_checkpoint(tmp_path / "d.pt", m, obj=obj_of(m), input_size=(64, 64), camera_size=(4, 4)))
    assert c["camera_size"] is None
    for bad in ((480,), (480, 0), (480.5, 640), "480x640"):
        with pytest.raises(ValueError, match="camera_size"):
            save_checkpoint(tmp_path / "e.pt", m, obj=obj_of(m), input_size=(64, 64), camera_K=K, camera_size=bad)
    old = torch.load(tmp_path / "a.pt", weights_only=True)
    del old["camera_size"]
    torch.save(old, tmp_path / "old.pt")
    c = load_checkpoint(tmp_path / "old.pt")
    assert "camera_size" not in c and isinstance(build_model(c), HVNet)


class _FullDisk:
    """``os.fdopen`` of a disk with ``room`` bytes left: the file takes that much, then fails as a full disk
    does (``OSError(ENOSPC)``)."""

    def __init__(self, real, room: int):
        self.real, self.room = real, room

    def __call__(self, fd, mode="r", *args, **kwargs):
        f = self.real(fd, mode, *args, **kwargs)
        room = self.room
        real_write = f.write

        def write(data):
            nonlocal room
            if len(data) > room:
                real_write(data[:room])
                room = 0
                raise OSError(errno.ENOSPC, "No space left on device")
            room -= len(data)
            return real_write(data)

        f.write = write
        return f


def test_a_full_disk_at_a_checkpoint_write_names_the_file_and_the_free_space_and_keeps_the_old_one(
    tmp_path, monkeypatch
):
    import hvnet.common.io as hio
    from hvnet.cli import error_line

    m = tiny_hvnet()
    path = save_checkpoint(tmp_path / "ckpts" / "last.pt", m, obj=obj_of(m), input_size=(64, 64), epoch=1)
    before = path.read_bytes()
    monkeypatch.setattr(hio.os, "fdopen", _FullDisk(os.fdopen, room=4096))
    with pytest.raises(NoSpaceError) as info:
        save_checkpoint(path, m, obj=obj_of(m), input_size=(64, 64), epoch=2)
    monkeypatch.undo()
    exc = info.value
    assert isinstance(exc, OSError) and exc.errno == errno.ENOSPC and exc.filename == str(path)
    line = error_line("train", exc)
    assert "\n" not in line and line.endswith(f": {path}") and "the earlier file is left as it was" in line
    free_mb = float(re.search(r"([\d.]+) MB free", line).group(1))
    assert free_mb == pytest.approx(shutil.disk_usage(path.parent).free / 1e6, rel=0.05, abs=5.0)
    needed_mb = float(re.search(r"([\d.]+) MB needed", line).group(1))
    assert needed_mb == pytest.approx(len(before) / 1e6, rel=0.05)  # the same network: the same size
    assert path.read_bytes() == before and load_checkpoint(path)["epoch"] == 1  # the previous checkpoint intact
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]  # no temp file left
    # a first write on a full disk: nothing there, nothing left behind
    monkeypatch.setattr(hio.os, "fdopen", _FullDisk(os.fdopen, room=0))
    with pytest.raises(NoSpaceError, match="nothing was written"):
        save_checkpoint(tmp_path / "ckpts" / "best.pt", m, obj=obj_of(m), input_size=(64, 64))
    assert [p.name for p in path.parent.iterdir()] == ["last.pt"]
