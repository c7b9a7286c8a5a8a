"""`roboat animate` draws a saved run, including a latch, into a GIF."""

from pathlib import Path

import pytest

from roboat.cli import main
from roboat.study.scenario import load_scenario, simulate


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    sc = load_scenario({"duration": 12.0, "platform": {"shape": "L3"},
                        "events": [{"t": 6.0, "kind": "latch", "cell": [1, 1]}]})
    d = tmp_path_factory.mktemp("run")
    simulate(sc).save(d)
    return d


def test_animate_writes_a_gif_whose_frames_change_with_the_latch(run_dir, tmp_path):
    from PIL import Image, ImageChops

    out = tmp_path / "a.gif"
    assert main(["animate", str(run_dir), "--out", str(out), "--speedup", "4"]) == 0
    im = Image.open(out)
    assert im.format == "GIF" and im.n_frames >= 10
    im.seek(1)
    early = im.convert("RGB")
    im.seek(im.n_frames - 1)
    late = im.convert("RGB")
    assert ImageChops.difference(early, late).getbbox() is not None


def test_animate_rejects_bad_inputs(run_dir, tmp_path, capsys):
    assert main(["animate", str(tmp_path), "--out", str(tmp_path / "a.gif")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    assert main(["animate", str(run_dir), "--out", str(tmp_path / "a.avi")]) == 2
    assert ".gif or .mp4" in capsys.readouterr().err
