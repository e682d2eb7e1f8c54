"""ROS bags (ROS 1 .bag, ROS 2 .db3 and .mcap) written by rosbags' own writers, read back exactly."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from support import run_imutrack

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from imutrack.drivers.logs import open_log  # noqa: E402
from imutrack.drivers.logs.detect import detect_format  # noqa: E402
from imutrack.errors import LogFormatError, MissingDependencyError, UsageError  # noqa: E402

STAMP0 = 1_700_000_000_500_000_000  # ns: header.stamp of the first IMU message
N = 40  # IMU messages, 100 Hz
IMU, MAG = "sensor_msgs/msg/Imu", "sensor_msgs/msg/MagneticField"


def imu_values(k: int):
    """Gyro (rad/s), acc (m/s^2), orientation (w, x, y, z) of IMU message k; orientation valid for k < 20."""
    half = 0.01 * k
    return ((0.1 + k, -0.2, 0.3 * k), (0.5, -0.25 * k, 9.75), (math.cos(half), 0.0, 0.0, math.sin(half)), k < 20)


def mag_tesla(j: int):
    return (2e-5 + 1e-7 * j, -3e-6, -4.5e-5 + 2e-7 * j)


def _stamp(types, ns: int):
    return types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(types, ros1: bool, ns: int, seq: int, frame_id: str = "imu_link"):
    header = types["std_msgs/msg/Header"]
    stamp = _stamp(types, ns)
    return header(seq=seq, stamp=stamp, frame_id=frame_id) if ros1 else header(stamp=stamp, frame_id=frame_id)


def imu_message(types, ros1: bool, k: int, frame_id: str = "imu_link"):
    gyr, acc, q, valid = imu_values(k)
    v3, quat = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    cov = np.zeros(9)
    orientation_cov = cov.copy()
    orientation_cov[0] = 0.01 if valid else -1.0
    return types[IMU](
        header=_header(types, ros1, STAMP0 + k * 10_000_000, k, frame_id),
        orientation=quat(x=q[1], y=q[2], z=q[3], w=q[0]), orientation_covariance=orientation_cov,
        angular_velocity=v3(x=gyr[0], y=gyr[1], z=gyr[2]), angular_velocity_covariance=cov,
        linear_acceleration=v3(x=acc[0], y=acc[1], z=acc[2]), linear_acceleration_covariance=cov)


def mag_message(types, ros1: bool, j: int):
    field = mag_tesla(j)
    return types[MAG](header=_header(types, ros1, STAMP0 + j * 20_000_000, j),
                      magnetic_field=types["geometry_msgs/msg/Vector3"](x=field[0], y=field[1], z=field[2]),
                      magnetic_field_covariance=np.zeros(9))


def write_bag(path, kind: str, imu_topics=("/imu/data",), mag: bool = True):
    """A bag in its real layout: IMU messages (received 3 ms after their stamp) and a magnetometer at 50 Hz."""
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    with writer:
        topics = [writer.add_connection(t, IMU, typestore=store) for t in imu_topics]
        mag_topic = writer.add_connection("/imu/mag", MAG, typestore=store) if mag else None
        for k in range(N):
            for c in topics:
                writer.write(c, STAMP0 + k * 10_000_000 + 3_000_000, serialize(imu_message(store.types, ros1, k), IMU))
            if mag_topic is not None and k % 2 == 0:
                writer.write(mag_topic, STAMP0 + k * 10_000_000 + 4_000_000,
                             serialize(mag_message(store.types, ros1, k // 2), MAG))
    return path


@pytest.fixture(params=["ros1", "db3", "mcap"])
def bag(request, tmp_path):
    name = "run.bag" if request.param == "ros1" else "run"
    return write_bag(tmp_path / name, request.param)


def test_imu_and_magnetometer_read_exactly_on_header_stamps(bag):
    rec = open_log(bag)
    assert rec.format == "rosbag" and len(rec) == N
    b = rec.batch
    np.testing.assert_array_equal(b.t, np.arange(N) * 10_000_000 / 1e9)  # header.stamp, not the receive time
    assert rec.metadata["t0_ns"] == STAMP0 and rec.metadata["topic"] == "/imu/data"
    for k in (0, 7, N - 1):
        gyr, acc, q, valid = imu_values(k)
        assert b.gyr[k].tolist() == list(gyr) and b.acc[k].tolist() == list(acc)
        if valid:
            assert rec.reference[k].tolist() == list(q)
        else:  # orientation_covariance[0] == -1: no orientation
            assert np.isnan(rec.reference[k]).all()
    # Magnetometer at 50 Hz on the even IMU stamps: exact there (tesla -> uT), the mean half way.
    np.testing.assert_allclose(b.mag[4], np.array(mag_tesla(2)) * 1e6, rtol=1e-15)
    np.testing.assert_allclose(b.mag[5], (np.array(mag_tesla(2)) + mag_tesla(3)) / 2 * 1e6, rtol=1e-12)
    assert np.isnan(b.mag[N - 1]).all()  # after the last magnetometer message
    assert "ENU" in rec.metadata["reference_frame"]


@pytest.mark.parametrize("kind", ["ros1", "db3", "mcap"])
def test_decoding_as_arrays_equals_rosbags_own_deserialisation(tmp_path, kind):
    """Messages of several lengths (frame_ids of 0 to 13 bytes) and, in ROS 2, both CDR byte orders."""
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    path = tmp_path / ("mixed.bag" if ros1 else "mixed")
    frames = ["", "a", "imu_link", "x" * 13]
    raws = []
    writer = Writer1(path) if ros1 else Writer2(
        path, version=9, storage_plugin=StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3)
    with writer:
        connection = writer.add_connection("/imu", IMU, typestore=store)
        for k in range(N):
            message = imu_message(store.types, ros1, k, frames[k % 4])
            raw = store.serialize_ros1(message, IMU) if ros1 else store.serialize_cdr(
                message, IMU, little_endian=k % 3 != 0)
            raws.append(raw)
            writer.write(connection, STAMP0 + k * 10_000_000, raw)
    rec = open_log(path)
    for k, raw in enumerate(raws):
        m = store.deserialize_ros1(raw, IMU) if ros1 else store.deserialize_cdr(raw, IMU)
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        assert rec.batch.t[k] == (stamp - STAMP0) / 1e9
        v, a, o = m.angular_velocity, m.linear_acceleration, m.orientation
        assert rec.batch.gyr[k].tolist() == [v.x, v.y, v.z] and rec.batch.acc[k].tolist() == [a.x, a.y, a.z]
        if m.orientation_covariance[0] != -1:
            assert rec.reference[k].tolist() == [o.w, o.x, o.y, o.z]
    assert rec.metadata["frame"] == "sensor (no frame_id)"  # the first message's frame_id is empty


def test_every_ros2_path_finds_the_bag(tmp_path):
    for kind, suffix in (("db3", ".db3"), ("mcap", ".mcap")):
        folder = write_bag(tmp_path / kind, kind, mag=False)
        storage = next(folder.glob(f"*{suffix}"))
        for path in (folder, storage):
            assert detect_format(path) == ("rosbag", path)
            assert len(open_log(path)) == N
    assert detect_format(write_bag(tmp_path / "one.bag", "ros1"))[0] == "rosbag"


def test_topic_is_chosen_or_must_be_named(tmp_path):
    path = write_bag(tmp_path / "two.bag", "ros1", imu_topics=("/imu/a", "/imu/b"))
    with pytest.raises(UsageError, match="/imu/a, /imu/b.*topic=TOPIC"):
        open_log(path)
    assert open_log(path, topic="/imu/b").metadata["topic"] == "/imu/b"
    with pytest.raises(UsageError, match="no topic '/nope'"):
        open_log(path, topic="/nope")
    with pytest.raises(UsageError, match="carries sensor_msgs/msg/MagneticField"):
        open_log(path, topic="/imu/mag")


def test_replay_serves_the_chosen_topic(tmp_path):
    import imutrack.simulator  # noqa: F401  (the registry as the service has it)
    from imutrack.drivers import open_source

    path = write_bag(tmp_path / "two.bag", "ros1", imu_topics=("/imu/a", "/imu/b"))
    source = open_source(f"replay:{path}?topic=/imu/b&speed=max")
    assert source.recording.metadata["topic"] == "/imu/b" and len(source.recording) == N


def test_a_damaged_bag_is_a_clear_error(tmp_path):
    path = write_bag(tmp_path / "cut.bag", "ros1")
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(LogFormatError, match="cut.bag"):
        open_log(path)


def test_without_the_extra_the_error_names_the_pip_install(tmp_path, monkeypatch):
    path = write_bag(tmp_path / "x.bag", "ros1")
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'imutrack\[ros\]'"):
        open_log(path)


def test_estimate_compares_with_the_messages_own_orientation(tmp_path):
    path = write_bag(tmp_path / "two.bag", "ros1", imu_topics=("/imu/a", "/imu/b"))
    status, out, err = run_imutrack("estimate", path, "--topic", "/imu/a", "--compare", "--json", "--mode", "gyro")
    assert status == 0, err
    row = json.loads(out)["files"][0]
    # Gyro mode aligned at the first valid reference; only the 20 messages with an orientation count.
    assert row["compare"]["samples"] == 20 and row["samples"] == N and row["format"] == "rosbag"
    status, _, err = run_imutrack("estimate", path, "--compare")
    assert status == 2 and "--topic" not in err and "topic=TOPIC" in err and "Traceback" not in err
