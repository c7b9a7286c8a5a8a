"""ROS 2 wire conventions: type names, final keyless structs, CDR byte-exact to rosbags."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from roboat.runtime import codec  # noqa: E402
from roboat.runtime.cyclone import dds_topic, loopback_config  # noqa: E402
from roboat.runtime.rosmsg import TYPES, dds_type_name, ros_type, typestore  # noqa: E402
from roboat.runtime.transport import ros_topic  # noqa: E402


def _fill(ros_name: str, rng: np.random.Generator, ours: bool):
    """The same message built twice: as our Cyclone type and as rosbags' class."""
    from rosbags.typesys.store import Nodetype

    ts = typestore()
    _, fields = ts.fielddefs[ros_name]
    vals = {}
    for name, (node, detail) in fields:
        vals[name] = _value(node, detail, rng, ours, Nodetype)
    cls = ros_type(ros_name) if ours else ts.types[ros_name]
    return cls(**vals)


def _value(node, detail, rng, ours, Nodetype):
    if node == Nodetype.BASE:
        t = detail[0]
        if t == "string":
            return "h0_f1,odom" if rng.random() < 0.5 else ""
        if t == "bool":
            return bool(rng.random() < 0.5)
        if t.startswith("float"):
            return float(np.float32(rng.normal())) if t == "float32" else float(rng.normal())
        bits = int("".join(c for c in t if c.isdigit()) or 8)
        return int(rng.integers(0, 2 ** (bits - 1) - 1))
    if node == Nodetype.NAME:
        state = rng.bit_generator.state
        return _fill(detail, rng, ours) if True else state
    sub, n = detail
    if node == Nodetype.ARRAY:
        items = [_value(*sub, rng, ours, Nodetype) for _ in range(n)]
    else:
        items = [_value(*sub, rng, ours, Nodetype) for _ in range(int(rng.integers(0, 4)))]
    if not ours and sub[0] == Nodetype.BASE and sub[1][0] not in ("string",):
        dt = {"float64": np.float64, "float32": np.float32, "bool": np.bool_, "uint8": np.uint8,
              "byte": np.uint8, "uint32": np.uint32, "int32": np.int32}.get(sub[1][0], np.int64)
        return np.array(items, dtype=dt)
    return items


@pytest.mark.parametrize("name", TYPES)
def test_cdr_is_byte_exact_to_rosbags(name):
    for seed in range(3):
        ours = _fill(name, np.random.default_rng(seed), True)
        ref = _fill(name, np.random.default_rng(seed), False)
        mine = bytes(ours.serialize())
        theirs = bytes(typestore().serialize_cdr(ref, name))
        assert mine[:4] == b"\x00\x01\x00\x00"  # CDR little endian, XCDR1 (plain CDR)
        assert mine.rstrip(b"\0") == theirs.rstrip(b"\0") and len(mine) - len(theirs) in (0, 1, 2, 3)
        back = type(ours).deserialize(bytes(typestore().serialize_cdr(ref, name)))
        assert bytes(back.serialize()) == mine


def test_type_names_final_and_keyless():
    from cyclonedds.idl._type_normalize import get_idl_annotations

    assert dds_type_name("nav_msgs/msg/Odometry") == "nav_msgs::msg::dds_::Odometry_"
    for name in TYPES:
        cls = ros_type(name)
        assert cls.__idl_typename__ == dds_type_name(name)
        ann = get_idl_annotations(cls)
        assert ann.get("extensibility") == "final" and not ann.get("keylist")
        _fill(name, np.random.default_rng(0), True).serialize()  # builds the machines
        assert cls.__idl__.keyless
    assert ros_type("std_msgs/msg/Header").__idl_typename__ == "std_msgs::msg::dds_::Header_"
    with pytest.raises(ValueError, match="unknown ROS 2 message type"):
        ros_type("nope_msgs/msg/Nothing")


def test_topic_names():
    assert ros_topic("roboat", "odom") == "/roboat/odom"
    assert ros_topic("/boats/one/", "thrusters/h3_f2/thrust") == "/boats/one/thrusters/h3_f2/thrust"
    assert ros_topic("roboat", "/clock") == "/clock"
    assert dds_topic("/roboat/odom") == "rt/roboat/odom"
    with pytest.raises(ValueError, match="namespace"):
        ros_topic("9bad", "odom")
    assert loopback_config().endswith("cyclonedds-loopback.xml")
    text = open(loopback_config()).read()
    assert "<AllowMulticast>false</AllowMulticast>" in text and "127.0.0.1" in text


def test_odometry_gates_and_yaw():
    T = ros_type
    y = np.array([1.0, -2.0, 3.0, -0.13])
    msg = codec.odometry_msg(T, 12.5, y, (0.2, 0.0))
    stamp, got = codec.odometry_measurement(msg)
    assert stamp == pytest.approx(12.5) and np.allclose(got, y)
    for bad in ([math.nan, 0, 0, 0], [1e6, 0, 0, 0], [0, 0, 0, 9.0], [0, 0, 0, math.inf]):
        with pytest.raises(codec.Rejected):
            codec.odometry_measurement(codec.odometry_msg(T, 1.0, np.array(bad, float), (0, 0)))
    msg.pose.pose.orientation.w = 3.0
    with pytest.raises(codec.Rejected, match="quaternion"):
        codec.odometry_measurement(msg)
    with pytest.raises(codec.Rejected, match="stamp"):
        codec.odometry_measurement(codec.odometry_msg(T, 0.0, y, (0, 0)))
    nan_r = codec.odometry_measurement(codec.odometry_msg(T, 1.0, np.array([0, 0, 0, math.nan]), (0, 0)))
    assert math.isnan(nan_r[1][3])  # a missing yaw rate keeps the pose


def test_thrust_values_by_name_and_platform_json():
    from roboat.model.platform import Platform

    T = ros_type
    p = Platform.from_shape("L3")
    arr = codec.thrust_array(T, p.thruster_names)
    arr.data = list(range(12))
    assert np.array_equal(codec.thrust_values(arr, p.thruster_names), np.arange(12.0))
    q = p.without_hull_id(1)  # the names say which thruster each value is for
    assert np.array_equal(codec.thrust_values(arr, q.thruster_names), [0, 1, 2, 3, 8, 9, 10, 11])
    arr.data = [1.0]
    with pytest.raises(codec.Rejected):
        codec.thrust_values(arr, p.thruster_names)
    assert codec.platform_from_json(codec.platform_json(q), p) == q
    for bad in ("{", '{"0": [0, 0], "1": [5, 5]}', "[]"):
        with pytest.raises(codec.Rejected):
            codec.platform_from_json(bad, p)


def test_path_message_round_trip():
    from roboat.model.reference import Racetrack

    T = ros_type
    ref = Racetrack(speed=0.2)
    msg = codec.path_msg(T, ref, 5.0, ds=0.5)
    back = codec.path_reference(msg, 0.2)
    assert back.length == pytest.approx(ref.length, rel=0.05)
    with pytest.raises(codec.Rejected):
        codec.path_reference(T("nav_msgs/msg/Path")(header=msg.header, poses=msg.poses[:1]), 0.2)
    sh = codec.ShiftedReference(ref, 10.0)
    assert np.allclose(sh.state(12.0), ref.state(2.0))
    assert np.allclose(sh.sample(11.0, 3, 0.2), ref.sample(1.0, 3, 0.2))
