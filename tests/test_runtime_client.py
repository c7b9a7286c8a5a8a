"""An independent ROS 2-style client drives a real ``roboat node`` (the CI interop test).

The client declares the ROS 2 types itself, the way idlc generates them from the ROS 2
message IDL (``module nav_msgs { module msg { module dds_ { struct Odometry_ ...``), with
nothing from roboat's runtime: its own participant and Cyclone configuration, its own
messages. It plays the boat on /clock, enables the node, and reads every thruster topic.
"""

# (no "from __future__ import annotations": Cyclone DDS reads the field types)

import math
import time
from dataclasses import dataclass, field

import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("rosbags")

from cyclonedds.core import WaitSet, ReadCondition, SampleState, ViewState, InstanceState  # noqa: E402
from cyclonedds.domain import Domain, DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.annotations import final  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.qos import Policy, Qos  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402

from runtime_helpers import SINGLE, node_process  # noqa: E402

DOMAIN = 160


# ---- ROS 2 types as a ROS 2 node on Cyclone DDS has them (builtin_interfaces, std_msgs, ...)
@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@final
@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@final
@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@final
@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@final
@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@final
@dataclass
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: float64 = 0.0


@final
@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@final
@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@final
@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


@final
@dataclass
class Bool(IdlStruct, typename="std_msgs::msg::dds_::Bool_"):
    data: bool = False


@final
@dataclass
class Clock(IdlStruct, typename="rosgraph_msgs::msg::dds_::Clock_"):
    clock: Time = field(default_factory=Time)


_XML = """<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any"><General>
<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces><AllowMulticast>false</AllowMulticast>
</General><Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers>
</Discovery></Domain></CycloneDDS>"""


def _t(s: float) -> Time:
    ns = int(round(s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def test_independent_ros2_client_drives_the_node():
    domain = Domain(DOMAIN, _XML)  # noqa: F841 - keeps this process's configuration
    dp = DomainParticipant(DOMAIN)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000),
                   Policy.Durability.Volatile, Policy.History.KeepLast(10))
    sensor = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))
    w_odom = DataWriter(dp, Topic(dp, "rt/roboat/odom", Odometry), qos=sensor)  # sensor-data QoS
    w_clock = DataWriter(dp, Topic(dp, "rt/clock", Clock), qos=sensor)
    w_en = DataWriter(dp, Topic(dp, "rt/roboat/enable", Bool), qos=reliable)
    r_arr = DataReader(dp, Topic(dp, "rt/roboat/thrust", Float64MultiArray), qos=reliable)
    names = [f"h0_f{k}" for k in range(1, 5)]
    r_f = {n: DataReader(dp, Topic(dp, f"rt/roboat/thrusters/{n}/thrust", Float64), qos=reliable)
           for n in names}
    ws = WaitSet(dp)
    ws.attach(ReadCondition(r_arr, SampleState.Any | ViewState.Any | InstanceState.Any))
    with node_process(SINGLE, DOMAIN, "--use-sim-time"):
        t = 500.0
        w_clock.write(Clock(clock=_t(t)))
        time.sleep(0.5)
        w_en.write(Bool(data=True))
        time.sleep(0.3)
        arrays, singles = [], {n: [] for n in names}
        E = 0.0
        for k in range(15):
            w_clock.write(Clock(clock=_t(t)))
            odom = Odometry(header=Header(stamp=_t(t), frame_id="odom"), child_frame_id="base_link")
            odom.pose.pose.position.x = E
            odom.twist.twist.linear.x = 0.2
            w_odom.write(odom)
            t_end = time.monotonic() + 3.0
            got = []
            while not got and time.monotonic() < t_end:
                ws.wait(50_000_000)
                got = [s for s in r_arr.take(10) if isinstance(s, Float64MultiArray)]
            assert got, f"no thrust command for sample {k}"
            arrays.append(got[-1])
            time.sleep(0.05)
            for n in names:
                singles[n] += [s.data for s in r_f[n].take(10) if isinstance(s, Float64)]
            t += 0.2
            E += 0.04  # the boat moves along the first straight at the path speed
    last = arrays[-1]
    assert last.layout.dim[0].label.split(",") == names  # stable hull ids name the entries
    assert len(last.data) == 4 and all(math.isfinite(v) and abs(v) <= 35 for v in last.data)
    assert last.data[0] > 0 and last.data[1] > 0  # f1, f2 push the hull forward along the path
    for i, n in enumerate(names):  # each thruster topic carries the same command
        assert singles[n] and any(abs(v - last.data[i]) < 1e-12 for v in singles[n])
