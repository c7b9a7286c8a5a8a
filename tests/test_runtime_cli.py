"""``roboat node | sim-node | sitl`` as a user meets them: bad input, the extra, a SITL run."""

from __future__ import annotations

import json
import socket
import types

import numpy as np
import pytest

from roboat.cli import main
from runtime_helpers import SINGLE


def test_missing_extra_names_the_install(monkeypatch, capsys, tmp_path):
    import roboat.runtime.extra as extra

    monkeypatch.setattr(extra.importlib.util, "find_spec", lambda name: None)
    for cmd in (["node", str(SINGLE)], ["sim-node", str(SINGLE)], ["sitl", str(SINGLE), "--out", str(tmp_path)]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert 'pip install "roboat[runtime]"' in err and "cyclonedds" in err
    assert not any(tmp_path.iterdir())  # no work done


def test_bad_input(capsys, tmp_path):
    pytest.importorskip("cyclonedds")
    assert main(["node", str(tmp_path / "nope.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["node", str(SINGLE), "--domain", "999"])
    assert e.value.code == 2 and "[0, 232]" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sitl", str(SINGLE)])  # --out is required
    assert "--out" in capsys.readouterr().err
    assert main(["node", str(SINGLE), "--ns", "9x", "--domain", "161"]) == 2
    assert "namespace" in capsys.readouterr().err


def test_sitl_fast_run_with_bag(tmp_path, capsys):
    pytest.importorskip("cyclonedds")
    rosbags = pytest.importorskip("rosbags")  # noqa: F841
    out, bag = tmp_path / "run", tmp_path / "bag"
    code = main(["sitl", str(SINGLE), "--out", str(out), "--rate", "10", "--duration", "8",
                 "--domain", "162", "--bag", str(bag), "--echo"])
    text = capsys.readouterr().out
    assert code == 0, text
    for name in ("metrics.json", "meta.json", "timeseries.csv", "sitl.json"):
        assert (out / name).is_file()
    fig = json.loads((out / "sitl.json").read_text())
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_samples"] >= 40 and m["mean_error_m"] < 0.2
    assert fig["lost_commands"] == 0 and fig["commands"] >= 40
    assert 0 < fig["latency_ms_median"] < 50 and fig["wire_latency_ms_median"] >= fig["latency_ms_median"] * 0.5
    assert "latency odometry -> thrust median" in text
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/roboat/odom"] == "nav_msgs/msg/Odometry"
        assert topics["/roboat/thrust"] == "std_msgs/msg/Float64MultiArray"
        assert {"/roboat/diagnostics", "/tf", "/roboat/reference", "/roboat/thrust_applied"} <= set(topics)
        n = 0
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections
                                                         if c.topic == "/roboat/thrust"]):
            msg = reader.deserialize(raw, conn.msgtype)
            assert len(msg.data) == 4 and np.all(np.isfinite(msg.data))
            n += 1
        assert n >= 40
    assert any(p.suffix == ".mcap" for p in bag.iterdir()) and (bag / "metadata.yaml").is_file()


def test_live_view_serves():
    pytest.importorskip("foxglove")
    from roboat.model.reference import Racetrack
    from roboat.runtime.record import LiveView

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    live = LiveView(port=port)
    try:
        node = types.SimpleNamespace(
            last={"x_hat": [0.1, 0.2, 0.3, 0, 0, 0], "names": ["h0_f1"], "forces": [1.0], "alpha": [1.0]},
            reference=Racetrack(), status="tracking", counters={"commands": 1})
        live.update(node)
        live.update(node)
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass  # the WebSocket server accepts connections
    finally:
        live.close()
