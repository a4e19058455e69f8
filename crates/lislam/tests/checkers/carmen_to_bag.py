"""Writes the scans of a lislam CARMEN log (ROBOTLASER1 lines) into a ROS 1 bag with
the independent `rosbags` library, so that lislam's own bag reader can be checked
against a writer it did not write.

usage: carmen_to_bag.py SCANS.log OUT.bag [none|bz2|lz4]
"""
import sys

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore


def main() -> None:
    src, dst = sys.argv[1], sys.argv[2]
    compression = sys.argv[3] if len(sys.argv) > 3 else "none"
    store = get_typestore(Stores.ROS1_NOETIC)
    LaserScan = store.types["sensor_msgs/msg/LaserScan"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    writer = Writer(dst)
    if compression != "none":
        writer.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    with writer:
        conn = writer.add_connection("/scan", LaserScan.__msgtype__, typestore=store)
        seq = 0
        for line in open(src, encoding="ascii"):
            t = line.split()
            if not t or t[0] != "ROBOTLASER1":
                continue
            start, res, max_range = float(t[2]), float(t[4]), float(t[5])
            n = int(t[8])
            ranges = np.array([float(v) for v in t[9 : 9 + n]], dtype=np.float32)
            stamp = t[-3]
            sec, _, frac = stamp.partition(".")
            nsec = int((frac + "000000000")[:9])
            msg = LaserScan(
                header=Header(seq=seq, stamp=Time(sec=int(sec), nanosec=nsec), frame_id="laser"),
                angle_min=start,
                angle_max=start + res * (n - 1),
                angle_increment=res,
                time_increment=0.0,
                scan_time=0.1,
                range_min=0.02,
                range_max=max_range,
                ranges=ranges,
                intensities=np.array([], dtype=np.float32),
            )
            ns = int(sec) * 1_000_000_000 + nsec + 1
            writer.write(conn, ns, store.serialize_ros1(msg, LaserScan.__msgtype__))
            seq += 1
    print(seq)


if __name__ == "__main__":
    main()
