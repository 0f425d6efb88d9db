"""Faults: the recorder killed (SIGKILL) or stopped (SIGTERM) while it records; `reindex` rebuilds the
killed bag. The recorder runs as `ros2 run agile_nav recorder`; the test publishes numbered messages
and reads the recorder's own count of messages on disk (`on_disk` on /diagnostics) before the kill."""
import io
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String

from conftest import ROS2RUN, make_node, ros2run, spin_until, stop_process, wait_for_subscribers

pytestmark = pytest.mark.usefixtures("installed")

TOPIC = "/fault_chatter"
CHUNK = 2048  # bytes: about 18 messages a chunk, so a kill finds several closed chunks and one open


def payload(i: int) -> str:
    return f"message {i:06d} " + "x" * 60  # one size for all: a chunk holds a known number of them


class Talker:
    """Publishes numbered messages and follows the recorder's diagnostics."""

    def __init__(self, ctx, executor):
        self.executor = executor
        self.node = make_node(ctx, executor, "fault_talker")
        self.pub = self.node.create_publisher(String, TOPIC, 100)
        self.status: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.sent = 0

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name == "recorder":
                self.status = {kv.key: kv.value for kv in st.values}

    def count(self, key: str) -> int:
        return int(self.status.get(key, -1))

    def publish(self, n: int, period: float = 0.01, until=None):
        """n more messages, `period` s apart; stops early when until() is true."""
        for _ in range(n):
            self.pub.publish(String(data=payload(self.sent)))
            self.sent += 1
            self.executor.spin_once(timeout_sec=0.0)
            time.sleep(period)
            if until is not None and until():
                return

    def wait_status(self, predicate, timeout: float = 20.0) -> bool:
        return spin_until(self.executor, lambda: bool(self.status) and predicate(), timeout)


def start_recorder(talker, bag: Path, *params: str):
    ros_args = ["-p", f"output:={bag}", "-p", f"topics:=['{TOPIC}']", "-p", "discovery_period:=0.2"]
    for p in params:
        ros_args += ["-p", p]
    proc = ros2run("recorder", ros_args=ros_args)
    assert wait_for_subscribers(talker.executor, talker.pub, 1, 30.0), \
        f"recorder never subscribed: {stop_process(proc, timeout=5)}"
    time.sleep(0.3)  # the subscription matched on both sides before the first message
    return proc


def record(ctx, executor, processes, bag: Path, n: int, done_key: str, *params: str):
    """Start the recorder, publish n messages, wait until its diagnostics count n `done_key`
    (`messages`: taken in, `on_disk`: flushed to the file)."""
    talker = Talker(ctx, executor)
    proc = start_recorder(talker, bag, *params)
    processes.append(proc)
    talker.publish(n)
    assert talker.wait_status(lambda: talker.count(done_key) == n), talker.status
    return talker, proc


def messages_in_complete_chunks(mcap_file: Path) -> int:
    """The messages a killed MCAP file holds in records written whole, counted by the `mcap` library's
    stream reader (which stops at the record the kill cut short): the reference reindex must meet."""
    from mcap.exceptions import McapError
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(mcap_file.read_bytes())).records:
            n += isinstance(rec, Message)
    except (McapError, struct.error):
        pass
    return n


def read_any(bag: Path) -> tuple[list[str], int, int]:
    """The payloads of TOPIC as rosbags' AnyReader gives them, and the bag's time range."""
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == TOPIC]
        data = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=conns)]
        return data, reader.start_time, reader.end_time


def read_mcap(mcap_file: Path) -> tuple[int, list[str]]:
    """(message count of the summary, decoded payloads) as Foxglove's `mcap` library reads the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with mcap_file.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stats = reader.get_summary().statistics
        data = [m.data for _, ch, _, m in reader.iter_decoded_messages() if ch.topic == TOPIC]
    return stats.message_count, data


def assert_killed(proc):
    rc, _, err = stop_process(proc, signal.SIGKILL, timeout=10)
    assert rc == -signal.SIGKILL, f"recorder rc {rc}: {err}"


def test_sigkill_mcap_bag_reindexed_holds_every_complete_chunk(ros_context, executor, tmp_path,
                                                               processes):
    """Chunks close by size only (flush_period an hour): the kill finds closed chunks and one open.
    Bound asserted: the bag holds exactly the messages in complete chunks, which is exactly what the
    recorder reported on disk, and less than one chunk (CHUNK bytes) short of all it received."""
    bag, n = tmp_path / "killed", 200
    talker, proc = record(ros_context, executor, processes, bag, n, "messages",
                          f"chunk_size:={CHUNK}", "flush_period:=3600.0")
    on_disk = talker.count("on_disk")
    assert_killed(proc)

    (mcap_file,) = bag.glob("*.mcap")
    assert not (bag / "metadata.yaml").exists()
    complete = messages_in_complete_chunks(mcap_file)
    per_chunk = CHUNK // len(payload(0)) + 1
    assert complete == on_disk
    assert 0 < n - complete <= per_chunk, (complete, n)  # the open chunk, and only it, was lost

    r = subprocess.run([str(ROS2RUN), "agile_nav", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"{complete} messages" in r.stdout and "not closed" in r.stderr

    data, start, end = read_any(bag)
    assert data == [payload(i) for i in range(complete)]  # the first ones, in order, none twice
    count, decoded = read_mcap(mcap_file)
    assert count == complete and decoded == data
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["ros_distro"] == "jazzy"
    assert meta["message_count"] == complete
    assert [(t["topic_metadata"]["name"], t["message_count"]) for t in meta["topics_with_message_count"]] \
        == [(TOPIC, complete)]
    assert meta["starting_time"]["nanoseconds_since_epoch"] == start
    assert meta["duration"]["nanoseconds"] == end - 1 - start  # AnyReader's end is the last stamp + 1


def test_sigkill_mid_stream_loses_at_most_the_unflushed_tail(ros_context, executor, tmp_path,
                                                             processes):
    """Killed while messages still arrive, with flush_period 0.2 s. Bound asserted: the bag holds the
    messages of the complete chunks (as the mcap library counts them), at least what the recorder
    reported on disk before the kill, at most what was sent, and they are the first ones sent."""
    from agile_nav.bag_reindex import reindex
    bag = tmp_path / "midstream"
    talker = Talker(ros_context, executor)
    proc = start_recorder(talker, bag, "flush_period:=0.2")
    processes.append(proc)
    talker.publish(1000, until=lambda: talker.count("on_disk") >= 100)
    on_disk, sent_before_kill = talker.count("on_disk"), talker.sent
    assert on_disk >= 100, talker.status
    assert_killed(proc)
    talker.publish(5)  # after the kill: must not matter

    (mcap_file,) = bag.glob("*.mcap")
    complete = messages_in_complete_chunks(mcap_file)
    result = reindex(bag)
    assert result.messages == complete and result.counts == {TOPIC: complete}
    assert on_disk <= complete <= sent_before_kill
    data, _, _ = read_any(bag)
    assert data == [payload(i) for i in range(complete)]
    assert read_mcap(mcap_file) == (complete, data)


def test_sigkill_after_flush_keeps_every_message(ros_context, executor, tmp_path, processes):
    """Once the recorder says all n are on disk (the periodic flush), the killed bag holds exactly n."""
    from agile_nav.bag_reindex import reindex
    bag, n = tmp_path / "flushed", 100
    _, proc = record(ros_context, executor, processes, bag, n, "on_disk", "flush_period:=0.2")
    assert_killed(proc)
    assert not (bag / "metadata.yaml").exists()

    assert reindex(bag).messages == n
    data, _, _ = read_any(bag)
    assert data == [payload(i) for i in range(n)]
    assert read_mcap(next(bag.glob("*.mcap"))) == (n, data)


def test_sigkill_sqlite3_bag_keeps_committed_messages(ros_context, executor, tmp_path, processes):
    """sqlite3: the flush commits; a kill leaves the committed rows and no metadata.yaml, which
    reindex writes."""
    from agile_nav.bag_reindex import reindex
    bag, n = tmp_path / "sq", 60
    _, proc = record(ros_context, executor, processes, bag, n, "on_disk", "storage:=sqlite3",
                     "flush_period:=0.2")
    assert_killed(proc)
    assert list(bag.glob("*.db3")) and not (bag / "metadata.yaml").exists()

    result = reindex(bag)
    assert (result.storage, result.messages) == ("sqlite3", n)
    assert not list(bag.glob("*-journal"))
    data, _, _ = read_any(bag)
    assert data == [payload(i) for i in range(n)]


def test_sigterm_bag_is_exact_and_reindex_changes_nothing(ros_context, executor, tmp_path,
                                                          processes):
    """SIGTERM with small chunks and a fast flush: every message, readable as it is; reindexing the
    clean bag keeps messages, counts and time range."""
    from agile_nav.bag_reindex import reindex
    bag, n = tmp_path / "term", 150
    _, proc = record(ros_context, executor, processes, bag, n, "messages", f"chunk_size:={CHUNK}",
                     "flush_period:=0.2")
    rc, _, err = stop_process(proc, signal.SIGTERM, timeout=20)
    assert rc == 0, err

    before = read_any(bag)
    assert before[0] == [payload(i) for i in range(n)]
    mcap_file = next(bag.glob("*.mcap"))
    assert read_mcap(mcap_file) == (n, before[0])
    result = reindex(bag)
    assert result.messages == n and result.dropped_bytes == 0 and not result.notes
    assert read_any(bag) == before
    assert read_mcap(mcap_file) == (n, before[0])


KILLED_WRITER = """
import os, signal, sys
from agile_nav.bagio import TYPESTORE, BagWriter
w = BagWriter(sys.argv[1])
w.add_topic("/fault_chatter", "std_msgs/msg/String")
msg = TYPESTORE.types["std_msgs/msg/String"]
for i in range(int(sys.argv[2])):
    w.write("/fault_chatter", 1_000_000 + i, bytes(TYPESTORE.serialize_cdr(msg(data=str(i)),
                                                                          "std_msgs/msg/String")))
    if i + 1 == int(sys.argv[3]):
        w.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def killed_bag(bag: Path, written: int, flushed: int) -> None:
    """A bag whose writer flushed `flushed` of `written` messages, then was SIGKILLed (no ROS)."""
    r = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(bag), str(written), str(flushed)],
                       capture_output=True, text=True, timeout=60, env=os.environ.copy())
    assert r.returncode == -signal.SIGKILL, r.stderr


def test_mission_reindexes_the_bag_of_a_killed_recorder(tmp_path):
    from agile_nav.eval.mission import recover_killed_bag
    bag = tmp_path / "bag"
    killed_bag(bag, written=80, flushed=50)
    assert recover_killed_bag(bag) == "bag reindexed after the recorder was killed: 50 messages"
    assert [int(m) for m in read_any(bag)[0]] == list(range(50))
    assert recover_killed_bag(bag) is None  # a bag with metadata is left alone
    assert recover_killed_bag(tmp_path / "never_written") is None


def test_reindex_of_a_bag_killed_before_any_flush_and_of_no_bag(tmp_path):
    from agile_nav.bag_reindex import reindex
    bag = tmp_path / "early"
    killed_bag(bag, written=10, flushed=0)  # only the header reached the file
    result = reindex(bag)
    assert result.messages == 0
    assert read_any(bag)[0] == []
    r = subprocess.run([str(ROS2RUN), "agile_nav", "reindex", str(tmp_path / "nothing")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "is not a bag directory" in r.stderr


@pytest.mark.parametrize("bad", ["flush_period:=0.0", "chunk_size:=0", f"chunk_size:={2 ** 21}"])
def test_recorder_refuses_bad_flush_settings(tmp_path, bad):
    proc = ros2run("recorder", ros_args=["-p", f"output:={tmp_path / 'b'}", "-p", bad])
    try:
        rc = proc.wait(timeout=60)
    finally:
        out, err = stop_process(proc, timeout=5)[1:]
    name = bad.split(":=")[0]
    assert rc != 0 and name in err, err
    assert not (tmp_path / "b").exists()
