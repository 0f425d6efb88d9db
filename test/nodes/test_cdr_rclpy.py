"""agile_nav.cdr against rclpy on this install: our bytes equal `rclpy.serialization.serialize_message`'s at
every byte that is not alignment padding (rclpy leaves padding, and the tail up to Fast CDR's size estimate,
uninitialised) over randomized messages of every hand-built type; rclpy reads our bytes back as the same
message, we read rclpy's; our bytes published through rclpy arrive at a normal subscriber as a normal
message and match what a raw subscriber gets from rclpy's own publish; the sim and controller nodes with
`serialized_io` publish the same content as with rclpy messages and reject malformed bytes."""
from __future__ import annotations

import re
import struct

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState

from agile_nav import cdr
from cdr_samples import WORDS, random_doubles, random_text  # noqa: F401
from agile_nav.robot import model as rm
from conftest import make_node, spin_until

N_RANDOM = 200
DEEP = QoSProfile(depth=500)


# ---------------------------------------------------------------- a reference layout from rosidl's introspection

PRIMITIVE_SIZES = {"boolean": 1, "octet": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
                   "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "float": 4, "double": 8}


def layout(msg, offset: int = 0, pads: set | None = None) -> tuple[int, set]:
    """(payload length, padding offsets) of a message in XCDR1, walked from its field types alone."""
    pads = set() if pads is None else pads
    for name, typ in msg.get_fields_and_field_types().items():
        offset = _field_layout(typ, getattr(msg, name), offset, pads)
    return offset, pads


def _align(offset: int, size: int, pads: set) -> int:
    new = offset + (-offset % size)
    pads.update(range(offset, new))
    return new


def _field_layout(typ: str, value, offset: int, pads: set) -> int:
    if typ in PRIMITIVE_SIZES:
        return _align(offset, PRIMITIVE_SIZES[typ], pads) + PRIMITIVE_SIZES[typ]
    if typ == "string":
        return _align(offset, 4, pads) + 4 + len(value.encode()) + 1
    seq = re.fullmatch(r"sequence<(.+)>", typ)
    fixed = re.fullmatch(r"(.+)\[(\d+)\]", typ)
    if seq:
        offset = _align(offset, 4, pads) + 4
    if seq or fixed:
        inner = (seq or fixed).group(1)
        for v in value:
            offset = _field_layout(inner, v, offset, pads)
        return offset
    return layout(value, offset, pads)[0]  # a nested message


def assert_same_bytes_as_rclpy(ours: bytes, msg) -> None:
    theirs = serialize_message(msg)
    size, pads = layout(msg)
    assert len(ours) == 4 + size, "our length is not the XCDR1 layout's"
    assert 0 <= len(theirs) - len(ours) <= cdr.TRAILING_SLACK, "rclpy's length"
    data = [i for i in range(len(ours)) if i - 4 not in pads]
    a, b = np.frombuffer(ours, np.uint8), np.frombuffer(theirs, np.uint8)
    diff = [i for i in data if a[i] != b[i]]
    assert not diff, f"bytes differ at {diff[:10]}: ours {ours.hex()} rclpy {theirs.hex()}"
    assert all(a[i + 4] == 0 for i in pads), "our padding is not zeros"


def messages_equal(a, b) -> bool:
    """Field by field, floats bit for bit (so NaN equals NaN)."""
    for name, typ in a.get_fields_and_field_types().items():
        x, y = getattr(a, name), getattr(b, name)
        if typ == "double":
            if struct.pack("<d", x) != struct.pack("<d", y):
                return False
        elif "double" in typ:
            if np.asarray(x, "<f8").tobytes() != np.asarray(y, "<f8").tobytes():
                return False
        elif hasattr(x, "get_fields_and_field_types"):
            if not messages_equal(x, y):
                return False
        elif isinstance(x, (list, tuple)):
            if list(x) != list(y):
                return False
        elif x != y:
            return False
    return True


# ---------------------------------------------------------------- random messages, both ways




def random_stamp(rng):
    return int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32))


def random_joint_state(rng):
    """(our bytes, the rclpy message) of one random JointState."""
    sec, nanosec = random_stamp(rng)
    frame = random_text(rng)
    names = [random_text(rng) for _ in range(int(rng.integers(0, 14)))]
    arrays = []
    for _ in range(3):
        kind = rng.integers(0, 3)
        n = 0 if kind == 0 else len(names) if kind == 1 else int(rng.integers(1, 20))
        arrays.append(random_doubles(rng, n))
    msg = JointState(name=names, position=arrays[0].tolist(), velocity=arrays[1].tolist(),
                     effort=arrays[2].tolist())
    msg.header.stamp, msg.header.frame_id = Time(sec=sec, nanosec=nanosec), frame
    return cdr.encode_joint_state(sec, nanosec, frame, names, *arrays), msg


def random_imu(rng):
    sec, nanosec = random_stamp(rng)
    frame = random_text(rng)
    o, oc, w, wc, a, ac = (random_doubles(rng, n) for n in (4, 9, 3, 9, 3, 9))
    msg = Imu()
    msg.header.stamp, msg.header.frame_id = Time(sec=sec, nanosec=nanosec), frame
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = o.tolist()
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = w.tolist()
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = a.tolist()
    msg.orientation_covariance, msg.angular_velocity_covariance = oc, wc
    msg.linear_acceleration_covariance = ac
    return cdr.encode_imu(sec, nanosec, frame, o, w, a, oc, wc, ac), msg


def odometry_message(sec, nanosec, frame, child, p, q, v, w) -> Odometry:
    msg = Odometry(child_frame_id=child)
    msg.header.stamp, msg.header.frame_id = Time(sec=sec, nanosec=nanosec), frame
    pose, twist = msg.pose.pose, msg.twist.twist
    pose.position.x, pose.position.y, pose.position.z = p.tolist()
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q.tolist()
    twist.linear.x, twist.linear.y, twist.linear.z = v.tolist()
    twist.angular.x, twist.angular.y, twist.angular.z = w.tolist()
    return msg


def random_odometry(rng):
    sec, nanosec = random_stamp(rng)
    frame, child = random_text(rng), random_text(rng)
    p, q, v, w, pc, tc = (random_doubles(rng, n) for n in (3, 4, 3, 3, 36, 36))
    msg = odometry_message(sec, nanosec, frame, child, p, q, v, w)
    msg.pose.covariance, msg.twist.covariance = pc, tc
    return cdr.encode_odometry(sec, nanosec, frame, child, p, q, v, w, pc, tc), msg


def random_clock(rng):
    sec, nanosec = random_stamp(rng)
    return cdr.encode_clock(sec, nanosec), Clock(clock=Time(sec=sec, nanosec=nanosec))


TYPES = {JointState: random_joint_state, Imu: random_imu, Odometry: random_odometry, Clock: random_clock}


def decoded_as_message(msg_type, data: bytes):
    """Our decoder's result, put into an rclpy message for comparison."""
    if msg_type is Clock:
        sec, nanosec = cdr.decode_clock(data)
        return Clock(clock=Time(sec=sec, nanosec=nanosec))
    if msg_type is JointState:
        d = cdr.decode_joint_state(data)
        msg = JointState(name=list(d.name), position=d.position.tolist(), velocity=d.velocity.tolist(),
                         effort=d.effort.tolist())
    elif msg_type is Imu:
        d = cdr.decode_imu(data)
        msg = Imu(orientation_covariance=d.orientation_covariance,
                  angular_velocity_covariance=d.angular_velocity_covariance,
                  linear_acceleration_covariance=d.linear_acceleration_covariance)
        o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        o.x, o.y, o.z, o.w = d.orientation_xyzw.tolist()
        w.x, w.y, w.z = d.angular_velocity.tolist()
        a.x, a.y, a.z = d.linear_acceleration.tolist()
    else:
        d = cdr.decode_odometry(data)
        msg = Odometry(child_frame_id=d.child_frame_id)
        msg.pose.covariance, msg.twist.covariance = d.pose_covariance, d.twist_covariance
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        p.x, p.y, p.z = d.position.tolist()
        q.x, q.y, q.z, q.w = d.orientation_xyzw.tolist()
        tw.linear.x, tw.linear.y, tw.linear.z = d.linear.tolist()
        tw.angular.x, tw.angular.y, tw.angular.z = d.angular.tolist()
    msg.header.stamp, msg.header.frame_id = Time(sec=d.sec, nanosec=d.nanosec), d.frame_id
    return msg


@pytest.mark.parametrize("msg_type", TYPES, ids=lambda t: t.__name__)
def test_our_bytes_are_rclpys_and_each_reads_the_other(msg_type):
    rng = np.random.default_rng(list(TYPES).index(msg_type))
    for _ in range(N_RANDOM):
        ours, msg = TYPES[msg_type](rng)
        assert_same_bytes_as_rclpy(ours, msg)
        assert messages_equal(deserialize_message(ours, msg_type), msg)
        assert messages_equal(decoded_as_message(msg_type, serialize_message(msg)), msg)


def test_the_layout_walker_agrees_with_hand_counted_bytes():
    """The reference used above, checked on one message counted by hand."""
    msg = JointState(name=["a"], position=[1.0])
    msg.header.frame_id = "xy"
    # stamp 8, "xy" 4+3 -> 15, pad 1, count 4 -> 20, "a" 4+2 -> 26, pad 2, count 4 -> 32, double -> 40, 2 counts
    assert layout(msg) == (48, {15, 26, 27})


# ---------------------------------------------------------------- through rclpy publishers and subscriptions


def test_published_bytes_arrive_as_normal_messages(ros_context, executor):
    node = make_node(ros_context, executor, "cdr_probe")
    received = {t: [] for t in TYPES}
    raw = {t: [] for t in TYPES}
    pubs = {}
    for t in TYPES:
        topic = f"/cdr_test/{t.__name__.lower()}"
        node.create_subscription(t, topic, received[t].append, DEEP)
        node.create_subscription(t, topic, raw[t].append, DEEP, raw=True)
        pubs[t] = node.create_publisher(t, topic, DEEP)
    assert spin_until(executor, lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()), 10.0)
    rng = np.random.default_rng(7)
    sent = {t: [TYPES[t](rng) for _ in range(30)] for t in TYPES}
    for t, pairs in sent.items():
        for ours, msg in pairs:
            pubs[t].publish(ours)   # our bytes
            pubs[t].publish(msg)    # rclpy's message
    assert spin_until(executor, lambda: all(len(received[t]) >= 60 and len(raw[t]) >= 60 for t in TYPES), 20.0), \
        {t.__name__: (len(received[t]), len(raw[t])) for t in TYPES}
    for t, pairs in sent.items():
        for i, (ours, msg) in enumerate(pairs):
            from_ours, from_rclpy = received[t][2 * i], received[t][2 * i + 1]
            assert isinstance(from_ours, t) and messages_equal(from_ours, msg)
            assert messages_equal(from_rclpy, msg)
            assert raw[t][2 * i] == ours  # our bytes pass through unchanged
            wire = raw[t][2 * i + 1]      # rclpy's own publish, as a raw subscription sees it
            assert len(wire) == len(ours)
            assert_same_bytes_as_rclpy(ours, msg)
            assert messages_equal(decoded_as_message(t, wire), msg)


# ---------------------------------------------------------------- the nodes


def _sim(ctx, executor, **params):
    defaults = {"world": "open", "lidar_rays": 200, "lidar_stream": False, "lockstep": True,
                "lockstep_start_timeout": 600.0, "imu_rate": 500.0}
    defaults.update(params)
    from agile_nav.nodes.sim_node import SimNode
    node = SimNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in defaults.items()])
    executor.add_node(node)
    return node


def test_sim_publishes_the_same_content_either_way(ros_context, executor):
    """A lockstep sim without a controller holds time; its state goes out once as bytes, once as messages."""
    sim = _sim(ros_context, executor)
    sample = sim.sim.imu()
    sim.sim.imu = lambda: sample  # one IMU reading (it is noisy) for both ways
    probe = make_node(ros_context, executor, "probe")
    topics = {JointState: "/joint_states", Imu: "/imu", Odometry: "/ground_truth/odom", Clock: "/clock"}
    boxes = {t: [] for t in topics}
    for t, topic in topics.items():
        probe.create_subscription(t, topic, boxes[t].append, DEEP)
    assert spin_until(executor, lambda: all(sim.count_subscribers(topic) >= 1 for topic in topics.values()), 10.0)
    got = {}
    for serialized in (True, False):
        for box in boxes.values():
            box.clear()
        sim.cfg.serialized_io = serialized
        sim._publish_state()  # noqa: SLF001
        assert spin_until(executor, lambda: all(boxes.values()), 10.0)
        got[serialized] = {t: box[-1] for t, box in boxes.items()}
    for t in topics:
        assert messages_equal(got[True][t], got[False][t]), t.__name__
    js = got[True][JointState]
    assert list(js.name) == list(rm.JOINT_NAMES) and len(js.position) == len(js.velocity) == len(js.effort) == 12
    assert got[True][Odometry].header.frame_id == "world" and got[True][Odometry].child_frame_id == "base_link"
    o = got[True][Imu].orientation
    assert np.allclose([o.w, o.x, o.y, o.z], sample.orientation)


@pytest.mark.parametrize("serialized", [True, False])
def test_sim_rejects_bad_commands_and_runs_on(ros_context, executor, serialized):
    sim = _sim(ros_context, executor, serialized_io=serialized, lockstep=False, real_time_factor=-1.0)
    probe = make_node(ros_context, executor, "probe")
    pub = probe.create_publisher(JointState, "/joint_commands", 10)
    assert spin_until(executor, lambda: pub.get_subscription_count() >= 1, 10.0)
    pub.publish(cdr.encode_joint_state(0, 0, "", rm.JOINT_NAMES, np.zeros(12))[:-3])  # truncated
    pub.publish(b"\x00\x00\x00\x00garbage!")  # big-endian header, nonsense
    pub.publish(JointState(name=["nope"], effort=[1.0]))  # well-formed, unknown joint
    # rclpy's own subscription drops the undecodable bytes before the node sees them
    assert spin_until(executor, lambda: sim.rejected >= (3 if serialized else 1), 10.0), sim.rejected
    if serialized:
        assert "malformed" in sim.status()["last_reject"] or "unknown" in sim.status()["last_reject"]
    pub.publish(cdr.encode_joint_state(0, 0, "", rm.JOINT_NAMES, rm.STANDING_Q, np.zeros(12), np.zeros(12)))
    assert spin_until(executor, lambda: sim.commands >= 1, 10.0)
    t0 = sim.sim.time
    assert spin_until(executor, lambda: sim.sim.time > t0 + 0.1, 20.0)  # still stepping


@pytest.mark.parametrize("serialized", [True, False])
def test_controller_answers_states_and_rejects_malformed_bytes(ros_context, executor, serialized):
    from agile_nav.nodes.controller_node import ControllerNode
    # on the ground truth: this test feeds /ground_truth/odom, whose raw path it checks
    ctl = ControllerNode(context=ros_context, parameter_overrides=[Parameter("serialized_io", value=serialized),
                                                                   Parameter("state_source", value="ground_truth")])
    executor.add_node(ctl)
    probe = make_node(ros_context, executor, "probe")
    pub_js = probe.create_publisher(JointState, "/joint_states", 10)
    pub_odom = probe.create_publisher(Odometry, "/ground_truth/odom", 10)
    pub_imu = probe.create_publisher(Imu, "/imu", 10)
    commands = []
    probe.create_subscription(JointState, "/joint_commands", commands.append, DEEP)
    assert spin_until(executor, lambda: min(pub_js.get_subscription_count(), pub_odom.get_subscription_count(),
                                            pub_imu.get_subscription_count(), ctl.count_subscribers("/joint_commands"))
                      >= 1, 10.0)
    # malformed bytes on all three inputs: rejected with a reason, nothing raised
    for pub in (pub_js, pub_odom, pub_imu):
        pub.publish(b"\x00\x01\x00\x00\x01\x00")
    if serialized:
        assert spin_until(executor, lambda: ctl.rejected >= 3, 10.0), ctl.rejected
        assert "truncated" in ctl.last_error
    # a standing state, stamped 0.5 s: the controller answers with a command of that stamp
    sec, nanosec = 0, 500_000_000
    pub_odom.publish(cdr.encode_odometry(sec, nanosec, "world", "base_link", [0, 0, 0.3], [0, 0, 0, 1],
                                         [0, 0, 0], [0, 0, 0]))
    pub_imu.publish(cdr.encode_imu(sec, nanosec, "imu_link", [0, 0, 0, 1], [0, 0, 0], [0, 0, 9.81]))
    pub_js.publish(cdr.encode_joint_state(sec, nanosec, "", rm.JOINT_NAMES, rm.STANDING_Q, np.zeros(12),
                                          np.zeros(12)))
    assert spin_until(executor, lambda: bool(commands), 10.0), ctl.last_error
    cmd = commands[-1]
    assert (cmd.header.stamp.sec, cmd.header.stamp.nanosec) == (sec, nanosec)
    assert list(cmd.name) == list(rm.JOINT_NAMES) and len(cmd.effort) == 12 and np.isfinite(cmd.effort).all()
    if serialized:
        assert ctl.imu.linear_acceleration[2] == 9.81 and np.allclose(ctl.imu.orientation, [1, 0, 0, 0])  # w first


@pytest.mark.parametrize("sim_serialized, controller_serialized", [(True, False), (False, True), (False, False)])
def test_lockstep_stand_with_either_path_on_either_side(ros_context, executor, sim_serialized, controller_serialized):
    """Bytes and messages are one wire format: the sim and the controller stand in lockstep whichever path
    each one takes (both serialized: test_controller_node)."""
    from agile_nav.nodes.controller_node import ControllerNode
    sim = _sim(ros_context, executor, serialized_io=sim_serialized, lockstep_timeout=0.5, imu_rate=250.0,
               lockstep_followers=["nobody:1.0"])
    ctl = ControllerNode(context=ros_context,
                         parameter_overrides=[Parameter("serialized_io", value=controller_serialized)])
    executor.add_node(ctl)
    assert spin_until(executor, lambda: sim.sim.time >= 0.5, 60.0), f"sim time {sim.sim.time}"
    assert sim.misses <= 2 and sim.rejected == 0 and ctl.rejected == 0
    assert ctl.steps >= 240 and not sim.sim.fallen
    assert ctl.imu is not None


def test_in_place_encoders_write_rclpys_bytes_message_after_message():
    """The sim's 500 Hz encoders reuse one buffer per stream: every message out of one encoder, with new
    stamps and values each time, is rclpy's serialization of that message (no value of an earlier one
    left behind); a JointState of another size falls back to the general encoder, still rclpy's bytes."""
    rng = np.random.default_rng(7)
    frame, child, names = random_text(rng), random_text(rng), [random_text(rng) for _ in range(12)]
    covariances = [random_doubles(rng, 9) for _ in range(3)]
    imu_enc = cdr.ImuEncoder(frame, *covariances)
    odom_enc = cdr.OdometryEncoder(frame, child)
    joint_enc = cdr.JointStateEncoder(frame, names)
    for i in range(N_RANDOM):
        sec, nanosec = random_stamp(rng)
        o, w, a = random_doubles(rng, 4), random_doubles(rng, 3), random_doubles(rng, 3)
        imu = Imu()
        imu.header.stamp, imu.header.frame_id = Time(sec=sec, nanosec=nanosec), frame
        imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = o.tolist()
        imu.angular_velocity.x, imu.angular_velocity.y, imu.angular_velocity.z = w.tolist()
        imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = a.tolist()
        imu.orientation_covariance, imu.angular_velocity_covariance, imu.linear_acceleration_covariance = covariances
        assert_same_bytes_as_rclpy(imu_enc.encode(sec, nanosec, o, w, a), imu)

        p, q, v, t = random_doubles(rng, 3), random_doubles(rng, 4), random_doubles(rng, 3), random_doubles(rng, 3)
        odom = odometry_message(sec, nanosec, frame, child, p, q, v, t)
        assert_same_bytes_as_rclpy(odom_enc.encode(sec, nanosec, p, q, v, t), odom)

        n = 12 if i % 4 else int(rng.integers(0, 20))  # now and then another size: the general path
        arrays = [random_doubles(rng, n) for _ in range(3)]
        joints = JointState(name=names, position=arrays[0].tolist(), velocity=arrays[1].tolist(),
                            effort=arrays[2].tolist())
        joints.header.stamp, joints.header.frame_id = Time(sec=sec, nanosec=nanosec), frame
        ours = joint_enc.encode(sec, nanosec, *arrays)
        assert_same_bytes_as_rclpy(ours, joints)
        assert messages_equal(deserialize_message(ours, JointState), joints)
