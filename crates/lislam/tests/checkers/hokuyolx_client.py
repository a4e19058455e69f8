"""Reads a lislam SCIP emulator with the independent PyPI client `hokuyolx` and prints
what it got as JSON: version and parameters, one GD scan, then streamed MD scans.

usage: hokuyolx_client.py PORT STREAMED_SCANS
"""
import json
import sys

from hokuyolx import HokuyoLX


def main() -> None:
    port, n = int(sys.argv[1]), int(sys.argv[2])
    laser = HokuyoLX(addr=("127.0.0.1", port), tsync=True, info=True, activate=True)
    version = laser.version()
    params = laser.sensor_parameters()
    _, single = laser.get_dist()
    streamed = [scan.tolist() for scan, _, _ in laser.iter_dist(scans=n)]
    laser.close()
    print(json.dumps({
        "version": version,
        "params": params,
        "single": single.tolist(),
        "streamed": streamed,
    }))


if __name__ == "__main__":
    main()
