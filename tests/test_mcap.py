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
        assert "alpha" in alpha[-1]
