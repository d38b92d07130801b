#!/usr/bin/env python3
"""Forward ``grid_map_msgs/GridMap`` (ROS 2) to the DreamFlow runtime.

A small rclpy node: it subscribes to a GridMap topic (elevation mapping's
output) and sends every map as the height-map datagrams of
``docs/height-map-feed.md`` (format version 1) to the runtime's
``io.map_udp`` address::

    python3 tools/ros2_bridge/gridmap_bridge.py \\
        --topic /elevation_mapping/elevation_map --udp 127.0.0.1:7411 \\
        --layers elevation

What it carries from the message: the named layers (``layers`` paired with
``data``), each ``Float32MultiArray`` in grid_map's column-major layout
(``layout.dim[0]`` "column_index", ``dim[1]`` "row_index"; a row-major
layout, ``dim[0]`` "row_index", is transposed), the circular-buffer start
index (``outer_start_index``, ``inner_start_index``), ``info.resolution``,
the map centre ``info.pose.position`` (x, y; grid_map maps are aligned
with their frame, the orientation is not used), ``header.frame_id`` (or
``--frame``) and ``header.stamp``. NaN cells stay NaN (unknown). Each
layer is cut into chunks of at most 320 cells; each datagram ends with the
CRC-32 of its bytes (CRC-32/ISO-HDLC, the value of ``zlib.crc32``).

rclpy and grid_map_msgs are imported only when the node runs, so the
conversion (``frame_from_gridmap``, ``encode_datagrams``) imports and is
tested without ROS (``tests/test_bridge.py``, with a stand-in message).
``--file OUT`` writes the datagrams of the first map received to a file,
the format ``io.map_file`` reads, and exits.
"""

from __future__ import annotations

import argparse
import math
import socket
import struct
import sys
import zlib
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"DFHM"
VERSION = 1
HEADER = struct.Struct("<4sBBBBIQfHHffHH16s16sIHHHH")
HEADER_LEN = 84
MAX_CHUNK_CELLS = 320
MAX_LAYERS = 8
MAX_CELLS = 65_536
NAME_LEN = 16

assert HEADER.size == HEADER_LEN


class BridgeError(ValueError):
    """A message that cannot be carried in the format."""


@dataclass
class MapFrame:
    """One map in the format's terms (layers column-major, float32)."""

    seq: int
    stamp_ns: int
    resolution: float
    size: tuple[int, int]
    position: tuple[float, float]
    start_index: tuple[int, int]
    frame_id: str
    layers: dict[str, np.ndarray] = field(default_factory=dict)


def name_field(name: str, what: str) -> bytes:
    """The NUL-padded 16-byte field of ``name``."""
    b = name.encode("utf-8")
    if len(b) > NAME_LEN or b"\0" in b:
        raise BridgeError(f"{what} {name!r}: longer than {NAME_LEN} bytes or contains NUL")
    return b.ljust(NAME_LEN, b"\0")


def layer_column_major(array) -> tuple[int, int, np.ndarray]:
    """``(nx, ny, cells)`` of a ``Float32MultiArray`` in grid_map layout:
    cells column-major (buffer index ``(i, j)`` at ``i + j nx``)."""
    dims = list(array.layout.dim)
    if len(dims) != 2:
        raise BridgeError(f"layer data has {len(dims)} dimensions, not 2")
    offset = int(getattr(array.layout, "data_offset", 0))
    data = np.asarray(array.data, dtype=np.float32)
    row_major = dims[0].label == "row_index"
    if row_major:
        nx, ny = int(dims[0].size), int(dims[1].size)
    else:
        # grid_map's own layout: outer "column_index" (ny), inner
        # "row_index" (nx); unlabeled arrays are taken as grid_map's.
        ny, nx = int(dims[0].size), int(dims[1].size)
    n = nx * ny
    if nx < 1 or ny < 1:
        raise BridgeError(f"empty layer ({nx} x {ny})")
    if data.size < offset + n:
        raise BridgeError(f"layer data holds {data.size - offset} cells, the layout says {n}")
    cells = data[offset : offset + n]
    if row_major:
        cells = cells.reshape(nx, ny).flatten(order="F")
    return nx, ny, np.ascontiguousarray(cells, dtype=np.float32)


def frame_from_gridmap(msg, seq: int, layers=None, frame_id=None) -> MapFrame:
    """The map of a ``grid_map_msgs/GridMap`` message (or any object with
    its fields): the layers named in ``layers`` (default: all), in that
    order; ``frame_id`` overrides the header's."""
    names = list(msg.layers)
    if len(names) != len(msg.data):
        raise BridgeError(f"{len(names)} layer names but {len(msg.data)} data arrays")
    wanted = names if layers is None else list(layers)
    if not 1 <= len(wanted) <= MAX_LAYERS:
        raise BridgeError(f"{len(wanted)} layers: the format carries 1 to {MAX_LAYERS}")
    res = float(msg.info.resolution)
    if not (math.isfinite(res) and res > 0):
        raise BridgeError(f"resolution {res}: must be finite and > 0")
    out = {}
    size = None
    for name in wanted:
        if name not in names:
            raise BridgeError(f"layer {name!r} not in the message (it has {names})")
        name_field(name, "layer")
        nx, ny, cells = layer_column_major(msg.data[names.index(name)])
        if size is not None and size != (nx, ny):
            raise BridgeError(f"layer {name!r} is {nx} x {ny}, others {size[0]} x {size[1]}")
        size = (nx, ny)
        out[name] = cells
    nx, ny = size
    if nx * ny > MAX_CELLS or nx > 0xFFFF or ny > 0xFFFF:
        raise BridgeError(f"{nx} x {ny} cells: the format carries at most {MAX_CELLS}")
    for axis, length, n in (("x", msg.info.length_x, nx), ("y", msg.info.length_y, ny)):
        if abs(float(length) / res - n) > 0.5:
            raise BridgeError(f"info.length_{axis} {length} m is not {n} cells of {res} m")
    si, sj = int(msg.outer_start_index), int(msg.inner_start_index)
    if not (0 <= si < nx and 0 <= sj < ny):
        raise BridgeError(f"start index ({si}, {sj}) outside {nx} x {ny}")
    frame = msg.header.frame_id if frame_id is None else frame_id
    name_field(frame, "frame id")
    stamp = msg.header.stamp
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    pos = msg.info.pose.position
    if not (math.isfinite(pos.x) and math.isfinite(pos.y)):
        raise BridgeError(f"position ({pos.x}, {pos.y}): must be finite")
    return MapFrame(
        seq=seq & 0xFFFFFFFF,
        stamp_ns=max(stamp_ns, 0),
        resolution=res,
        size=(nx, ny),
        position=(float(pos.x), float(pos.y)),
        start_index=(si, sj),
        frame_id=frame,
        layers=out,
    )


def encode_datagrams(m: MapFrame) -> list[bytes]:
    """Every datagram of the map, in chunk order (layer by layer)."""
    nx, ny = m.size
    cells = nx * ny
    per_layer = -(-cells // MAX_CHUNK_CELLS)
    count = len(m.layers) * per_layer
    if count > 0xFFFF:
        raise BridgeError(f"{count} chunks: at most 65,535")
    frame = name_field(m.frame_id, "frame id")
    out = []
    index = 0
    for layer, (name, data) in enumerate(m.layers.items()):
        data = np.asarray(data, dtype="<f4")
        if data.size != cells:
            raise BridgeError(f"layer {name!r} holds {data.size} cells, not {cells}")
        lname = name_field(name, "layer")
        for first in range(0, cells, MAX_CHUNK_CELLS):
            part = data[first : first + MAX_CHUNK_CELLS]
            head = HEADER.pack(
                MAGIC,
                VERSION,
                len(m.layers),
                layer,
                0,
                m.seq,
                m.stamp_ns,
                m.resolution,
                nx,
                ny,
                m.position[0],
                m.position[1],
                m.start_index[0],
                m.start_index[1],
                frame,
                lname,
                first,
                part.size,
                index,
                count,
                0,
            )
            body = head + part.tobytes()
            out.append(body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF))
            index += 1
    return out


def parse_addr(addr: str) -> tuple[str, int]:
    host, _, port = addr.rpartition(":")
    if not host or not port.isdigit():
        raise BridgeError(f"{addr!r}: expected HOST:PORT")
    return host.strip("[]"), int(port)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--topic", default="/elevation_mapping/elevation_map")
    p.add_argument("--udp", default="127.0.0.1:7411", help="the runtime's io.map_udp")
    p.add_argument("--layers", nargs="+", help="layers to forward (default: all)")
    p.add_argument("--frame", help="frame id to send instead of the header's")
    p.add_argument("--file", help="write the first map to this file and exit")
    args, ros_args = p.parse_known_args(argv)
    try:
        import rclpy
        from grid_map_msgs.msg import GridMap
        from rclpy.node import Node
    except ImportError as e:
        print(f"gridmap_bridge: needs ROS 2 (rclpy, grid_map_msgs): {e}", file=sys.stderr)
        return 2
    target = parse_addr(args.udp)
    sock = socket.socket(socket.AF_INET6 if ":" in target[0] else socket.AF_INET, socket.SOCK_DGRAM)

    class Bridge(Node):
        def __init__(self):
            super().__init__("dreamflow_gridmap_bridge")
            self.seq = 0
            self.done = False
            self.create_subscription(GridMap, args.topic, self.on_map, 1)

        def on_map(self, msg):
            try:
                datagrams = encode_datagrams(frame_from_gridmap(msg, self.seq, args.layers, args.frame))
            except BridgeError as e:
                self.get_logger().warning(f"map not forwarded: {e}")
                return
            self.seq += 1
            if args.file:
                with open(args.file, "wb") as f:
                    f.write(b"".join(datagrams))
                self.done = True
                return
            for d in datagrams:
                try:
                    sock.sendto(d, target)
                except OSError as e:
                    self.get_logger().warning(f"{args.udp}: {e}")
                    break

    rclpy.init(args=ros_args)
    node = Bridge()
    try:
        while rclpy.ok() and not node.done:
            rclpy.spin_once(node, timeout_sec=0.5)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
