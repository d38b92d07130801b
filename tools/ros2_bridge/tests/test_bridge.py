"""The GridMap bridge without ROS: a stand-in message object in
grid_map's layout, the datagrams checked field by field, and a round trip
through the runtime's own decoder (``dreamflow maps decode``)."""

from __future__ import annotations

import json
import math
import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gridmap_bridge as gb  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


def array_msg(cells_ij: np.ndarray, row_major: bool = False, offset: int = 0):
    """A Float32MultiArray stand-in holding the (nx, ny) matrix
    ``cells_ij`` (index (i, j): x, y) as grid_map lays it out."""
    nx, ny = cells_ij.shape
    if row_major:
        dims = [NS(label="row_index", size=nx, stride=nx * ny), NS(label="column_index", size=ny, stride=ny)]
        flat = cells_ij.flatten(order="C")
    else:
        dims = [NS(label="column_index", size=ny, stride=nx * ny), NS(label="row_index", size=nx, stride=nx)]
        flat = cells_ij.flatten(order="F")
    data = [0.0] * offset + flat.astype(np.float32).tolist()
    return NS(layout=NS(dim=dims, data_offset=offset), data=data)


def gridmap(layers: dict, res=0.1, pos=(1.5, -0.25), start=(3, 5), frame="odom", row_major=False):
    nx, ny = next(iter(layers.values())).shape
    return NS(
        header=NS(frame_id=frame, stamp=NS(sec=12, nanosec=345)),
        info=NS(resolution=res, length_x=nx * res, length_y=ny * res, pose=NS(position=NS(x=pos[0], y=pos[1], z=0.0))),
        layers=list(layers),
        basic_layers=[],
        data=[array_msg(v, row_major) for v in layers.values()],
        outer_start_index=start[0],
        inner_start_index=start[1],
    )


def sample_layers(nx=23, ny=19):
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    elevation = (0.01 * i - 0.02 * j + 0.5).astype(np.float32)
    elevation[2 % nx, 7 % ny] = np.nan
    elevation[nx - 1, 0] = np.nan
    variance = (0.001 * (i + nx * j)).astype(np.float32)
    return {"elevation": elevation, "variance": variance}


def test_datagrams_follow_the_documented_format():
    layers = sample_layers()
    m = gb.frame_from_gridmap(gridmap(layers), seq=41)
    ds = gb.encode_datagrams(m)
    nx, ny = 23, 19
    per_layer = math.ceil(nx * ny / 320)
    assert len(ds) == 2 * per_layer
    cells = {name: [] for name in layers}
    for k, d in enumerate(ds):
        assert len(d) <= 1368
        head = gb.HEADER.unpack_from(d)
        (
            magic,
            ver,
            nlayers,
            layer,
            _,
            seq,
            stamp,
            res,
            sx,
            sy,
            px,
            py,
            si,
            sj,
            frame,
            lname,
            first,
            n,
            index,
            count,
            _,
        ) = head
        assert (magic, ver, nlayers, seq, stamp) == (b"DFHM", 1, 2, 41, 12_000_000_345)
        assert (sx, sy, si, sj) == (nx, ny, 3, 5)
        assert res == pytest.approx(0.1) and (px, py) == (1.5, -0.25)
        assert frame.rstrip(b"\0") == b"odom"
        assert (index, count) == (k, 2 * per_layer)
        assert layer == k // per_layer and first == (k % per_layer) * 320
        assert len(d) == 84 + 4 * n + 4
        (crc,) = struct.unpack_from("<I", d, len(d) - 4)
        assert crc == zlib.crc32(d[:-4])
        cells[lname.rstrip(b"\0").decode()].extend(np.frombuffer(d[84:-4], "<f4"))
    for name, v in layers.items():
        # column-major: buffer index (i, j) at i + j nx
        np.testing.assert_array_equal(np.array(cells[name]), v.flatten(order="F"))


def test_row_major_layout_and_data_offset_give_the_same_datagrams():
    layers = sample_layers(7, 5)
    a = gb.encode_datagrams(gb.frame_from_gridmap(gridmap(layers, start=(6, 1)), 1))
    b = gb.encode_datagrams(gb.frame_from_gridmap(gridmap(layers, start=(6, 1), row_major=True), 1))
    assert a == b
    msg = gridmap(layers, start=(6, 1))
    msg.data = [array_msg(v, offset=3) for v in layers.values()]
    assert gb.encode_datagrams(gb.frame_from_gridmap(msg, 1)) == a


def test_layer_selection_and_frame_override():
    layers = sample_layers(4, 4)
    m = gb.frame_from_gridmap(gridmap(layers, start=(0, 0)), 2, layers=["variance"], frame_id="map")
    assert list(m.layers) == ["variance"] and m.frame_id == "map"
    ds = gb.encode_datagrams(m)
    assert len(ds) == 1 and ds[0][56:72].rstrip(b"\0") == b"variance"


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda m: setattr(m.info, "resolution", 0.0), "resolution"),
        (lambda m: setattr(m.info, "resolution", float("nan")), "resolution"),
        (lambda m: setattr(m, "outer_start_index", 23), "start index"),
        (lambda m: setattr(m.info, "length_x", 9.0), "length_x"),
        (lambda m: setattr(m.header, "frame_id", "a-frame-id-longer-than-16"), "frame id"),
        (lambda m: setattr(m, "layers", ["elevation"]), "layer names"),
        (lambda m: setattr(m.info.pose.position, "x", float("inf")), "position"),
        (lambda m: m.data[1].layout.dim.pop(), "dimensions"),
        (lambda m: setattr(m.data[0], "data", m.data[0].data[:-1]), "cells"),
    ],
)
def test_messages_the_format_cannot_carry_are_refused(change, needle):
    msg = gridmap(sample_layers())
    change(msg)
    with pytest.raises(gb.BridgeError, match=needle):
        gb.frame_from_gridmap(msg, 0)


def test_too_many_cells_and_unknown_layers_are_refused():
    big = {"elevation": np.zeros((300, 300), np.float32)}
    with pytest.raises(gb.BridgeError, match="at most"):
        gb.frame_from_gridmap(gridmap(big), 0)
    with pytest.raises(gb.BridgeError, match="not in the message"):
        gb.frame_from_gridmap(gridmap(sample_layers()), 0, layers=["traversability"])


def dreamflow_bin():
    env = os.environ.get("DREAMFLOW_BIN")
    if env:
        assert Path(env).exists(), f"DREAMFLOW_BIN={env} does not exist"
        return env
    # the newest build: a stale one may not have `maps decode` yet
    found = [p for p in (ROOT / "target" / k / "dreamflow" for k in ("release", "debug")) if p.exists()]
    if found:
        return str(max(found, key=lambda p: p.stat().st_mtime))
    pytest.skip("no dreamflow binary (set DREAMFLOW_BIN or cargo build -p dreamflow-cli)")


def test_the_runtime_decodes_what_the_bridge_encodes(tmp_path):
    layers = sample_layers()
    # Two maps back to back: the decoder reports the last complete one.
    first = gb.encode_datagrams(gb.frame_from_gridmap(gridmap(layers), 6))
    layers2 = {k: v + 1.0 for k, v in layers.items()}
    second = gb.encode_datagrams(gb.frame_from_gridmap(gridmap(layers2, start=(0, 18)), 7))
    f = tmp_path / "map.dfhm"
    f.write_bytes(b"".join(first + second))
    out = subprocess.run([dreamflow_bin(), "maps", "decode", str(f)], capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    assert doc["datagrams"] == len(first) + len(second) and doc["undecodable"] == 0
    meta = doc["map"]
    assert meta["seq"] == 7 and meta["frame_id"] == "odom"
    assert meta["size"] == [23, 19] and meta["start_index"] == [0, 18]
    assert meta["resolution"] == pytest.approx(0.1) and meta["position"] == [1.5, -0.25]
    assert meta["stamp_ns"] == 12_000_000_345 and meta["layer_count"] == 2
    for name, v in layers2.items():
        got = doc["layers"][name]
        assert got["complete"] and got["counters"]["crc_errors"] == 0 and got["counters"]["maps"] == 2
        want = v.flatten(order="F")
        assert len(got["data"]) == want.size
        for g, w in zip(got["data"], want, strict=True):
            if np.isnan(w):
                assert g is None
            else:
                assert g == pytest.approx(float(w), abs=0, rel=1e-7)


def test_a_corrupted_datagram_is_refused_by_the_runtime(tmp_path):
    ds = gb.encode_datagrams(gb.frame_from_gridmap(gridmap(sample_layers()), 3))
    bad = bytearray(ds[1])
    bad[100] ^= 0x01
    ds[1] = bytes(bad)
    f = tmp_path / "bad.dfhm"
    f.write_bytes(b"".join(ds))
    out = subprocess.run([dreamflow_bin(), "maps", "decode", str(f)], capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    elevation = doc["layers"]["elevation"]
    assert not elevation["complete"] and elevation["counters"]["crc_errors"] == 1
    assert doc["layers"]["variance"]["complete"]


def test_without_ros_the_node_says_so(capsys):
    try:
        import rclpy  # noqa: F401

        pytest.skip("rclpy is installed here")
    except ImportError:
        pass
    assert gb.main(["--udp", "127.0.0.1:7411"]) == 2
    assert "needs ROS 2" in capsys.readouterr().err
