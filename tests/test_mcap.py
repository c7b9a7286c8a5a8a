"""`roboat run --mcap` writes a Foxglove-readable MCAP: channels, schemas, counts, order."""

import json

import pytest

from roboat.cli import main

pytest.importorskip("mcap_protobuf")


def test_run_writes_an_mcap_that_reads_back(tmp_path):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    sc = tmp_path / "s.toml"
    sc.write_text('duration = 8.0\n[platform]\nshape = "L3"\n'
                  '[[events]]\nt = 4.0\nkind = "latch"\ncell = [1, 1]\n')
    out = tmp_path / "run"
    assert main(["run", str(sc), "--out", str(out), "--mcap", "--quiet", "--no-plots"]) == 0
    with open(out / "run.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic: (summary.schemas[c.schema_id].name, summary.statistics.channel_message_counts[cid])
                  for cid, c in summary.channels.items()}
        assert topics["/tf"] == ("foxglove.FrameTransform", 41)
        assert topics["/platform"] == ("foxglove.SceneUpdate", 41)
        assert topics["/reference"] == ("foxglove.SceneUpdate", 1)
        assert topics["/alpha"][1] == 41 and topics["/timing"][1] == 41
        times = [m.log_time for _, _, m in reader.iter_messages(topics=["/tf"])]
        assert times == sorted(times) and times[1] - times[0] == 200_000_000
        hulls = []
        for _, _, m in reader.iter_messages(topics=["/platform"]):
            upd = SceneUpdate()
            upd.ParseFromString(m.data)
            hulls.append(len(upd.entities[0].cubes))
        assert hulls[0] == 3 and hulls[-1] == 4  # the latch shows
        alpha = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/alpha"])]
        assert "g_trans" in alpha[-1]
        events = [(m.log_time, json.loads(m.data)) for _, _, m in reader.iter_messages(topics=["/events"])]
        assert [(t, e["event"], e["n_hulls"]) for t, e in events] == [(4_000_000_000, "latch", 4)]
        assert len(events[0][1]["tau_max"]) == 3  # the controller's bound after the latch
        every = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
        assert every == sorted(every)  # written in log-time order


def test_an_unannounced_failure_is_in_metrics_meta_and_the_mcap(tmp_path):
    from mcap.reader import make_reader

    sc = tmp_path / "f.toml"
    sc.write_text('duration = 12.0\n[platform]\nshape = "L3"\n[[events]]\nt = 4.0\n'
                  'kind = "thruster_failure"\nhull = 0\nthruster = "f1"\nknown = false\n')
    out = tmp_path / "run"
    assert main(["run", str(sc), "--out", str(out), "--mcap", "--quiet", "--no-plots"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "meta.json").read_text())
    assert meta["detected_faults"] == m["detected_faults"] and m["faults_detected"] >= 1
    found = {f["thruster"]: f for f in m["detected_faults"]}
    f = found["h0_f1"]
    assert f["t_fault"] == 4.0 and f["true_failure"]
    assert 0 < f["delay_s"] == pytest.approx(f["t_found"] - 4.0) and f["delay_s"] < 3.0
    # h2_f2 sits where h0_f1 does (same column of B): if the monitor removed it first, the
    # record says it was no injected failure
    assert all(not g["true_failure"] and g["delay_s"] is None
               for name, g in found.items() if name != "h0_f1")
    with open(out / "run.mcap", "rb") as fh:
        faults = [json.loads(msg.data) for _, _, msg in make_reader(fh).iter_messages(topics=["/faults"])]
    assert faults == m["detected_faults"]
