"""hvnet.eval.card and scripts/results_card.py: Wilson intervals against hand-computed values, card rows
from synthetic run folders laid out as `hvnet eval` / `hvnet demo` / `hvnet train` write them."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from hvnet.eval.card import CARD_HEADER, card_row, card_table, format_recall, read_run, recall_count, wilson_interval


def test_wilson_interval_matches_hand_computed_values():
    # 23 of 50, z = 1.959964: p = 0.46, z²/n = 0.0768292, 1 + z²/n = 1.0768292,
    # centre = (0.46 + 0.0384146) / 1.0768292 = 0.462854,
    # half = 1.959964 / 1.0768292 · √(0.46·0.54/50 + 3.841459/10000) = 1.820125 · 0.0731584 = 0.133157
    low, high = wilson_interval(23, 50)
    assert low == pytest.approx(0.329697, abs=2e-6) and high == pytest.approx(0.596011, abs=2e-6)
    # the textbook case 5 of 10: 0.2366 … 0.7634
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    # k = 0 and k = n: the closed forms z²/(n + z²) and n/(n + z²); the normal approximation would give 0 width
    assert wilson_interval(0, 10) == pytest.approx((0.0, 3.841459 / 13.841459), abs=1e-6)
    assert wilson_interval(40, 40) == pytest.approx((40 / 43.841459, 1.0), abs=1e-6)


def test_wilson_interval_and_recall_count_reject_bad_input():
    for k, n in ((-1, 10), (11, 10), (0, 0), (1.0, 10)):
        with pytest.raises(ValueError):
            wilson_interval(k, n)
    assert recall_count(0.46, 50) == 23 and recall_count(1 / 48 * 7, 48) == 7
    with pytest.raises(ValueError, match="not k/50"):
        recall_count(0.461, 50)
    assert format_recall(23, 50) == "23/50 = 0.460 [0.33, 0.60]"


def _write(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))


def _train_summary(steps: int, seconds: float, images: list[int]) -> dict:
    return {"stage": "all", "steps": steps, "seconds": seconds, "history": [{"train": {"images": i}} for i in images]}


def _entry(add, proj, n, kp, crop="localizer"):
    return {"add_s_recall": add, "proj2d_recall": proj, "num_instances": n, "num_images": n, "kp_err_px_mean": kp} | (
        {"crop": crop} if crop else {}
    )


@pytest.fixture
def eval_run(tmp_path):
    """An `hvnet eval` folder of a zoom-in LM-O checkpoint whose training run folder exists."""
    train = tmp_path / "train"
    _write(train / "metrics.json", _train_summary(2600, 1278.0, [8000, 12800]))
    ev = tmp_path / "eval"
    _write(ev / "metrics.json", {"hvnet": _entry(0.46, 0.36, 50, 13.66), "pvnet": _entry(0.08, 0.22, 50, 14.97)})
    _write(
        ev / "eval_info.json",
        {"dataset": {"name": "lmo", "split": "test"}, "crop": "localizer", "ckpt": str(train / "checkpoints/best.pt")},
    )
    return ev


def test_card_row_of_an_eval_folder(eval_run):
    run = read_run(eval_run)
    row = card_row(run, name="driller", command="hvnet eval ckpt=X", machine="Zen 5")
    cells = dict(zip([*CARD_HEADER, "hv add", "hv 2d", "pv add", "pv 2d", "hv kp", "pv kp"], row, strict=True))
    assert cells["run"] == "driller" and cells["command"] == "`hvnet eval ckpt=X`" and cells["machine"] == "Zen 5"
    assert cells["images seen"] == "20 800 (2600 steps)" and cells["train time"] == "21.3 min"
    assert cells["split"] == "lmo test, 50 instances, whole frames, localiser boxes"
    assert cells["hv add"] == "23/50 = 0.460 [0.33, 0.60]"
    assert cells["pv add"].startswith("4/50 = 0.080 [0.03, 0.19]")
    assert cells["hv 2d"].startswith("18/50 = 0.360") and cells["hv kp"] == "13.66" and cells["pv kp"] == "14.97"


def test_a_missing_method_and_a_missing_training_folder_give_dashes(tmp_path):
    ev = tmp_path / "eval"
    _write(ev / "metrics.json", {"hvnet": _entry(0.5, 0.8, 40, 3.74, crop=None)})
    row = card_row(read_run(ev))
    assert row[0] == "eval" and row[1:5] == ["–", "–", "–", "–"]
    assert row[5] == "dataset –, 40 instances, whole frames"
    assert row[6] == "20/40 = 0.500 [0.35, 0.65]" and row[8:10] == ["–", "–"]


def test_read_run_refuses_a_training_folder_and_an_empty_one(tmp_path):
    _write(tmp_path / "train" / "metrics.json", _train_summary(10, 5.0, [80]))
    with pytest.raises(ValueError, match="training summary"):
        read_run(tmp_path / "train")
    with pytest.raises(ValueError, match="no metrics.json"):
        read_run(tmp_path / "nothing")


@pytest.fixture
def demo_run(tmp_path):
    """An `hvnet demo` out_dir: eval files at the top, train_hvnet/, eval_crop_gt/, onboard/, timings.json."""
    out = tmp_path / "demo"
    _write(out / "train_hvnet" / "metrics.json", _train_summary(1035, 660.0, [4000, 4280]))
    _write(out / "metrics.json", {"hvnet": _entry(0.5, 0.8, 40, 3.74), "pvnet": _entry(0.175, 0.6, 40, 5.47)})
    _write(
        out / "eval_info.json",
        {
            "dataset": {"name": "data", "split": "test"},
            "crop": "localizer",
            "ckpt": str(out / "train_hvnet/checkpoints/best.pt"),
        },
    )
    _write(out / "eval_crop_gt" / "metrics.json", {"hvnet": _entry(0.525, 0.825, 40, 3.41, "gt")})
    _write(out / "onboard" / "onboard.json", {"images": 40, "ok": 40, "add_recall": 0.5, "proj2d_recall": 0.8})
    _write(out / "timings.json", {"data (synth)": 8.5, "train HVNet": 665.0, "eval": 9.4, "export + parity": 90.1})
    return out


def _script():
    path = Path(__file__).resolve().parents[2] / "scripts" / "results_card.py"
    spec = importlib.util.spec_from_file_location("results_card", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_card_table_of_a_demo_folder_has_the_crop_gt_and_onboard_columns(demo_run):
    table = card_table([read_run(demo_run)], names=["demo"], commands=["hvnet demo out_dir=D"], machine="Zen 3")
    header, sep, row = table.splitlines()
    titles = [c.strip() for c in header.strip("|").split("|")]
    cells = dict(zip(titles, [c.strip() for c in row.strip("|").split("|")], strict=True))
    assert sep.count("|") == header.count("|")
    assert cells["train time"] == "11.0 min (demo 12.9 min)" and cells["images seen"] == "8 280 (1035 steps)"
    assert cells["hvnet ADD(-S) crop=gt"] == "21/40 = 0.525 [0.37, 0.67]" and cells["pvnet ADD(-S) crop=gt"] == "–"
    assert cells["onboard runtime ADD(-S)"] == "20/40 = 0.500 [0.35, 0.65]"
    assert cells["pvnet ADD(-S)"] == "7/40 = 0.175 [0.09, 0.32]"


def test_the_script_prints_the_rows_and_takes_the_command_from_hydra(eval_run, demo_run, capsys):
    (eval_run / ".hydra").mkdir()
    (eval_run / ".hydra" / "overrides.yaml").write_text("- ckpt=runs/x/checkpoints/best.pt\n- data.obj_id=8\n")
    assert _script().main([str(eval_run), str(demo_run), "--machine", "Zen 5", "--names", "driller", "demo"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4
    assert "| driller | `hvnet eval ckpt=runs/x/checkpoints/best.pt data.obj_id=8` |" in lines[2]
    assert lines[3].startswith("| demo | – |") and "20/40 = 0.500 [0.35, 0.65]" in lines[3]
    assert "23/50 = 0.460 [0.33, 0.60]" in lines[2] and "| Zen 5 |" in lines[2]
