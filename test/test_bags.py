"""core.bags on files written by the mcap library (with chunk CRCs, as ROS's rosbag2 writes them)."""

import pytest
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from dels3d_ros.core.bags import BagError, BagSource


def write_strings(path, n=500):
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start()
        schema = w.register_schema("std_msgs/msg/String", SchemaEncoding.ROS2, b"string data")
        channel = w.register_channel("/chatter", MessageEncoding.CDR, schema)
        for i in range(n):
            text = f"hello {i:04d}\x00".encode()
            w.add_message(channel, log_time=i * 10**6, publish_time=i * 10**6,
                          data=b"\x00\x01\x00\x00" + len(text).to_bytes(4, "little") + text)
        w.finish()


def test_a_flipped_byte_inside_a_chunk_is_a_bad_record_not_a_wrong_message(tmp_path):
    good = tmp_path / "good.mcap"
    write_strings(good)
    assert len(list(BagSource(good).messages())) == 500
    with open(good, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(good.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x01       # one bit, inside the message data
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"bad.mcap: bad record after \d+ good messages: CRCValidationError"):
        list(BagSource(bad).messages())


def test_our_rosbag2_writes_chunk_crcs_so_a_flipped_bit_is_refused_and_the_intact_bag_reads_everywhere(tmp_path):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.rosbag2 import Reader

    from dels3d_ros.core.bags import BagSink, typestore_with

    ts = typestore_with()
    with BagSink(tmp_path / "rec", ts, chunk_size=1 << 14) as sink:       # small chunks: several
        for i in range(3000):
            msg = ts.types["std_msgs/msg/String"](data=f"hello {i:04d}")
            sink.write("/chatter", "std_msgs/msg/String", i * 10**6, ts.serialize_cdr(msg, "std_msgs/msg/String"))
    with Reader(tmp_path / "rec") as r:                                   # rosbags, through metadata.yaml
        assert r.message_count == 3000 and [c.topic for c in r.connections] == ["/chatter"]
        texts = [ts.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages()]
    assert texts == [f"hello {i:04d}" for i in range(3000)]
    mcap = tmp_path / "rec" / "rec.mcap"
    assert [m.ros_msg.data for m in read_ros2_messages(str(mcap))][-1] == "hello 2999"      # the mcap library
    with open(mcap, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 1 and all(c.compression == "" for c in chunks)
    data = bytearray(mcap.read_bytes())
    data[chunks[1].chunk_start_offset + chunks[1].chunk_length // 2] ^= 0x01
    mcap.write_bytes(bytes(data))
    played = []
    with pytest.raises(BagError, match=r"rec: bad record after \d+ good messages: CRCValidationError"):
        played.extend(BagSource(tmp_path / "rec").messages())
    assert 0 < len(played) < 3000            # the first chunk played, the damaged one refused
