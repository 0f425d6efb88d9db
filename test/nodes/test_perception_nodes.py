"""The odometry and mapping nodes in-process: types, frames, QoS, sim time, late subscribers, bad input.

Scans come from the simulator's lidar carried along a clear path through the `corridor` world.
"""
from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid, Odometry
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, Imu, PointCloud2
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from agile_nav.conversions import (OdomState, cloud_to_msg, grid_from_msg, odometry_to_msg, sec_to_stamp,
                                   stamp_to_sec)
from agile_nav.nodes.common import diagnostic_values
from agile_nav.conversions import edf_from_msg
from agile_nav.nodes.mapping_node import MappingNode
from agile_nav.nodes.odometry_node import OdometryNode
from agile_nav.params import ParameterError
from conftest import collect, make_node, spin_until, wait_for_subscribers

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
N_SCANS = 25


@pytest.fixture(scope="module")
def corridor_scans():
    from agile_nav.eval.perception import KinematicLidar, clear_path
    from agile_nav.sim.world import World
    world = World.load("corridor")
    path = clear_path(world, x_range=(1.0, 1.0 + 0.1 * (N_SCANS - 1)))
    lidar = KinematicLidar(world, rays=10000)
    return world, path, lidar, [lidar.scan(*p) for p in path]


def imu_msg(t: float) -> Imu:
    m = Imu()
    m.header.frame_id = "imu_link"
    m.header.stamp = sec_to_stamp(t)
    m.orientation.w = 1.0  # level (the path keeps the trunk level; yaw is ignored)
    return m


def gt_odom_msg(lidar, p, t: float) -> Odometry:
    T = lidar.base_pose(*p)
    w, z = np.cos(p[2] / 2), np.sin(p[2] / 2)
    return odometry_to_msg(OdomState(t, T[:3, 3], np.array([w, 0.0, 0.0, z]), np.zeros(3), np.zeros(3), "world"))


def statuses(diags: list, name: str) -> list:
    return [s for d in diags for s in d.status if s.name == name]


def test_odometry_and_mapping_nodes_chain_in_sim_time(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    x0, y0, yaw0 = path[0]
    sim_time = [Parameter("use_sim_time", value=True)]
    odo = OdometryNode(context=ros_context, parameter_overrides=sim_time + [
        Parameter("initial_pose", value=[float(x0), float(y0), lidar.height, 0.0, 0.0, float(yaw0)])])
    mapping = MappingNode(context=ros_context, parameter_overrides=sim_time + [
        Parameter("bounds", value=list(world.bounds)), Parameter("odom_topic", value="/odom")])
    executor.add_node(odo)
    executor.add_node(mapping)
    feeder = make_node(ros_context, executor, "feeder")
    pub_points = feeder.create_publisher(PointCloud2, "/points", 10)
    pub_imu = feeder.create_publisher(Imu, "/imu", 50)
    pub_clock = feeder.create_publisher(Clock, "/clock", 10)
    odoms = collect(feeder, Odometry, "/odom", 50)
    maps = collect(feeder, OccupancyGrid, "/map", LATCHED)
    edfs = collect(feeder, Image, "/edf", LATCHED)
    markers = collect(feeder, MarkerArray, "/mapping/markers", 10)
    diags = collect(feeder, DiagnosticArray, "/diagnostics", 50)
    assert wait_for_subscribers(executor, pub_points, 2) and wait_for_subscribers(executor, pub_imu, 1)
    assert wait_for_subscribers(executor, pub_clock, 2)

    def feed(k: int, cloud: PointCloud2 | None = None) -> None:
        t = 0.1 * (k + 1)
        pub_clock.publish(Clock(clock=sec_to_stamp(t)))
        pub_imu.publish(imu_msg(t))
        pub_points.publish(cloud if cloud is not None else cloud_to_msg(scans[k], "lidar_link", t))
        n = len(odoms)
        spin_until(executor, lambda: len(odoms) > n, 3.0)

    for k in range(N_SCANS):
        if k == 10:  # bad scans in between: wrong frame, empty, NaN-laden; the nodes keep going
            t = 0.1 * (k + 1) - 0.05
            for bad in (cloud_to_msg(scans[k], "camera", t), cloud_to_msg(np.zeros((0, 3)), "lidar_link", t),
                        cloud_to_msg(np.full((3000, 3), np.nan), "lidar_link", t)):
                pub_points.publish(bad)
            spin_until(executor, lambda: False, 0.3)
        feed(k)
    assert spin_until(executor, lambda: len(odoms) >= N_SCANS and maps and edfs, 10.0)

    # /odom: type, frames, stamp = the scan's, pose on the path, covariances filled
    o = odoms[-1]
    assert (o.header.frame_id, o.child_frame_id) == ("odom", "base_link")
    assert stamp_to_sec(o.header.stamp) == pytest.approx(0.1 * N_SCANS)
    truth = lidar.base_pose(*path[-1])
    p = o.pose.pose.position
    assert np.hypot(p.x - truth[0, 3], p.y - truth[1, 3]) < 0.1  # 2.4 m from a standing start at 1 m/s
    cov = np.array(o.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(cov) > 0) and np.all(np.diag(np.array(o.twist.covariance).reshape(6, 6)) > 0)
    assert o.twist.twist.linear.x == pytest.approx(1.0, abs=0.25)  # 0.1 m per 0.1 s, base_link frame
    assert len(odoms) == N_SCANS  # every good scan, none of the bad ones

    # /map and /edf on the same grid, same header; sim-time stamps
    m, e = maps[-1], edfs[-1]
    assert m.header.frame_id == "map" and m.header == e.header
    assert 0.0 < stamp_to_sec(m.header.stamp) <= 0.1 * N_SCANS + 1e-6
    grid = grid_from_msg(m)
    assert grid.resolution == pytest.approx(0.05) and grid.origin[:2] == pytest.approx(world.bounds[:2])
    edf = edf_from_msg(e)
    assert edf.shape == grid.data.shape == (m.info.height, m.info.width)
    occupied = grid.data > 50
    free = (grid.data >= 0) & (grid.data < 30)
    assert occupied.sum() > 500 and free.sum() > 5000
    assert np.all(edf[occupied] < 0) and edf[free].min() > 0
    # one occupancy policy, the planner's: obstacle = /map value >= occupied_percent (51) or unknown
    np.testing.assert_array_equal(edf < 0, (grid.data >= 51) | (grid.data < 0))
    assert markers and {mk.ns for mk in markers[-1].markers} == {"local_window", "local_occupied"}

    # skips are reported on /diagnostics with their reasons; processing time too
    # (the 1 Hz wall-clock status may have gone out before the bad scans: wait for one after them)
    assert spin_until(executor, lambda: any(int(diagnostic_values(s).get("skipped", 0)) >= 2  # empty + NaN (+ frame)
                                            for s in statuses(diags, "odometry")), 3.0)
    odo_vals = [diagnostic_values(s) for s in statuses(diags, "odometry")]
    assert any("process_last_ms" in v for v in odo_vals)
    assert spin_until(executor, lambda: any(int(diagnostic_values(s).get("integrated", 0)) == N_SCANS
                                            for s in statuses(diags, "mapping")), 3.0)

    # reset: the next pose is initial_pose again
    client = feeder.create_client(Trigger, "/odometry/reset")
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(Trigger.Request())
    assert spin_until(executor, fut.done, 5.0) and fut.result().success
    n = len(odoms)
    pub_points.publish(cloud_to_msg(scans[-1], "lidar_link", 0.1 * N_SCANS + 0.1))
    assert spin_until(executor, lambda: len(odoms) > n, 5.0)
    p = odoms[-1].pose.pose.position
    assert (p.x, p.y) == pytest.approx((x0, y0), abs=1e-6)
    # a scan from 0.3 s ago is skipped; time jumping back by seconds (a sim reset) restarts the pipeline
    t_last = 0.1 * N_SCANS + 0.1
    for t in (t_last - 0.3, 0.1):
        pub_points.publish(cloud_to_msg(scans[0], "lidar_link", t))
        spin_until(executor, lambda: False, 0.5)
    assert [stamp_to_sec(o.header.stamp) for o in odoms[n:]] == pytest.approx([t_last, 0.1])
    p = odoms[-1].pose.pose.position
    assert (p.x, p.y) == pytest.approx((x0, y0), abs=1e-6)


def test_mapping_node_qos_late_subscriber_and_bad_odometry(ros_context, executor, corridor_scans):
    world, path, lidar, scans = corridor_scans
    mapping = MappingNode(context=ros_context, parameter_overrides=[
        Parameter("bounds", value=list(world.bounds)), Parameter("odom_topic", value="/ground_truth/odom"),
        Parameter("update_rate", value=5.0)])
    executor.add_node(mapping)
    feeder = make_node(ros_context, executor, "feeder")
    pub_points = feeder.create_publisher(PointCloud2, "/points", 10)
    pub_odom = feeder.create_publisher(Odometry, "/ground_truth/odom", 50)
    assert wait_for_subscribers(executor, pub_points, 1) and wait_for_subscribers(executor, pub_odom, 1)
    bad = gt_odom_msg(lidar, path[0], 0.05)
    bad.pose.pose.position.x = float("nan")
    pub_odom.publish(bad)  # ignored with a warning
    for k in range(9):
        t = 0.1 * (k + 1)
        if k < 8:  # clouds with per-point times (0..0.09 s): each waits for the odometry covering it
            times = np.linspace(0.0, 0.09, len(scans[k]))
            pub_points.publish(cloud_to_msg(scans[k], "lidar_link", t, time=times))
        pub_odom.publish(gt_odom_msg(lidar, path[k], t))
        spin_until(executor, lambda: False, 0.03)
    assert spin_until(executor, lambda: mapping.integrated >= 8, 5.0), mapping.integrated
    assert spin_until(executor, lambda: mapping.published >= 1, 5.0)

    # the offered QoS of /map and /edf: RELIABLE + TRANSIENT_LOCAL, depth 1
    # (discovery carries reliability and durability; the history depth only the publisher knows)
    for topic, pub in (("/map", mapping.map_pub), ("/edf", mapping.edf_pub)):
        (info,) = feeder.get_publishers_info_by_topic(topic)
        q = info.qos_profile
        assert (q.reliability, q.durability) == (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL), topic
        assert pub.qos_profile.depth == 1 and pub.qos_profile.history.name == "KEEP_LAST"
    # a subscriber that joins after the last publication still gets the map (and its EDF)
    spin_until(executor, lambda: False, 0.5)
    published = mapping.published
    late = make_node(ros_context, executor, "late_listener")
    maps = collect(late, OccupancyGrid, "/map", LATCHED)
    edfs = collect(late, Image, "/edf", LATCHED)
    assert spin_until(executor, lambda: maps and edfs, 5.0)
    assert mapping.published == published  # nothing new was sent: the durable sample arrived
    assert maps[0].header.frame_id == "map" and maps[0].header.stamp == edfs[0].header.stamp
    assert (np.frombuffer(bytes(maps[0].data), np.int8) > 50).sum() > 300
    # all good scans integrated, the NaN odometry ignored, no points outside this grid
    assert mapping.integrated == 8 and mapping.mapper.outside_grid_total == 0


def test_inconsistent_parameters_stop_the_nodes_and_bad_changes_are_refused(ros_context, executor):
    with pytest.raises(ParameterError, match="(?s)voxel_size = -1.0 is out of range.*initial_pose = .* 3 or 6 values"):
        OdometryNode(context=ros_context, parameter_overrides=[Parameter("initial_pose", value=[1.0, 2.0]),
                                                               Parameter("voxel_size", value=-1.0)])
    with pytest.raises(ParameterError, match=r"bounds = \[0.0, 1.0\] is out of range: must be 4 values"):
        MappingNode(context=ros_context, parameter_overrides=[Parameter("bounds", value=[0.0, 1.0])])
    with pytest.raises(ParameterError, match="p_min < p_miss < 0.5 < p_hit"):
        MappingNode(context=ros_context, parameter_overrides=[Parameter("p_hit", value=0.2)])
    odo = OdometryNode(context=ros_context)
    executor.add_node(odo)
    # a malformed initial_pose at run time is refused with a reason; a good one is taken for the next reset
    bad = odo.set_parameters([Parameter("initial_pose", value=[1.0, 2.0])])[0]
    assert not bad.successful and "pose" in bad.reason
    assert odo.set_parameters([Parameter("initial_pose", value=[1.0, 2.0, 0.5])])[0].successful
    assert not odo.set_parameters([Parameter("voxel_size", value=0.3)])[0].successful  # start-up only
