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
