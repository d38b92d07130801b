"""The Python bindings: shapes and types, determinism (two runs, and the
bytes of the Rust CLI for the same seed and commands), auto-reset records,
and input checks."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

import dreamflow_sim as ds

ROOT = pathlib.Path(__file__).resolve().parents[4]


def dreamflow_bin() -> pathlib.Path:
    """The `dreamflow` CLI: $DREAMFLOW_BIN, or built here (release)."""
    env = os.environ.get("DREAMFLOW_BIN")
    if env:
        return pathlib.Path(env)
    subprocess.run(
        ["cargo", "build", "-q", "--release", "-p", "dreamflow-cli"], cwd=ROOT, check=True
    )
    return ROOT / "target" / "release" / "dreamflow"


def commands(steps: int, envs: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, size=(steps, envs, 3)).astype(np.float32)


def run_python(envs, seed, cmds, count_resets=False, **kw):
    """The trace bytes (and, with count_resets, how many environments
    reset at least once)."""
    env = ds.BatchEnv(envs, seed, **kw)
    out = [ds.trace_bytes(env.observations())]
    reset = np.zeros(envs, bool)
    for c in cmds:
        o = env.step(np.ascontiguousarray(c))
        reset |= o["done"].astype(bool)
        out.append(ds.trace_bytes(o))
    resets = int(reset.sum())
    data = b"".join(out)
    return (data, resets) if count_resets else data


def test_shapes_types_and_occlusion():
    env = ds.BatchEnv(3, 1, density=0.4)
    o = env.step(np.zeros((3, 3), np.float32))
    assert o["local"].shape == (3, *ds.LOCAL_SHAPE) == (3, 30, 20)
    assert o["extended"].shape == (3, *ds.EXTENDED_SHAPE) == (3, 60, 40)
    assert o["state"].shape == (3, len(ds.STATE_FIELDS))
    assert o["local"].dtype == np.float32 and o["done"].dtype == np.uint8
    assert np.isfinite(o["extended"]).all(), "the extended map is exact"
    assert np.isnan(o["local"]).any(), "the local map has occluded cells"
    s = env.scenario(0)
    assert s["heights"].shape == (80, 80) and s["shortest"] > 0


def test_same_seed_same_bits_and_seed_matters():
    cmds = commands(200, 4, 3)
    a = run_python(4, 11, cmds)
    assert a == run_python(4, 11, cmds)
    assert a != run_python(4, 12, cmds)


@pytest.mark.parametrize(
    "source,steps",
    # 1,100 steps pass the 20 s limit: every environment resets (new
    # scenario, new seeds) within the trace.
    [("training", 1100), ("pits", 300), ("maze-hard", 300)],
)
def test_python_matches_the_rust_cli_bit_for_bit(tmp_path, source, steps):
    envs, seed = 4, 7
    cmds = commands(steps, envs, 5)
    cmd_file = tmp_path / "cmds.f32"
    cmd_file.write_bytes(cmds.astype("<f4").tobytes())
    out = tmp_path / "trace.bin"
    subprocess.run(
        [
            str(dreamflow_bin()),
            "sim",
            "trace",
            "--envs",
            str(envs),
            "--seed",
            str(seed),
            "--density",
            "0.3",
            "--source",
            source,
            "--commands",
            str(cmd_file),
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
    )
    rust = out.read_bytes()
    py, resets = run_python(envs, seed, cmds, density=0.3, source=source, count_resets=True)
    if steps > 1000:
        assert resets == envs, f"only {resets} of {envs} environments reset"
    assert len(py) == len(rust)
    assert py == rust
    print(
        f"\n{source}: {steps} steps x {envs} envs, {resets} envs reset, "
        f"{len(py)} bytes identical in Rust and Python"
    )


def test_trace_of_a_scenario_file_matches_python(tmp_path):
    """`sim trace --file` against `BatchEnv(file=...)`: a file without start
    and goal (sampled from the batch seed) and with a 2 s time limit of its
    own, overridden by neither; then with an explicit override on both sides."""
    (tmp_path / "rooms.pgm").write_bytes((ROOT / "tools/sim/scenarios/rooms.pgm").read_bytes())
    base = (ROOT / "tools/sim/scenarios/rooms.yaml").read_text()
    f = tmp_path / "rooms-short.yaml"
    f.write_text(base + "time_limit: 2\nrobot: {noise_rel: 0.1}\n")
    envs, seed, steps = 3, 5, 300
    cmds = commands(steps, envs, 8)
    cmd_file = tmp_path / "cmds.f32"
    cmd_file.write_bytes(cmds.astype("<f4").tobytes())
    for extra, kw in [([], {}), (["--success-radius", "0.8"], {"success_radius": 0.8})]:
        out = tmp_path / "trace.bin"
        subprocess.run(
            [str(dreamflow_bin()), "sim", "trace", "--envs", str(envs), "--seed", str(seed)]
            + ["--file", str(f), "--commands", str(cmd_file), "--out", str(out), *extra],
            check=True,
            capture_output=True,
        )
        py, resets = run_python(envs, seed, cmds, count_resets=True, file=str(f), **kw)
        assert resets == envs, "the file's 2 s limit resets every environment"
        assert py == out.read_bytes()


def test_auto_reset_and_records():
    env = ds.BatchEnv(2, 0, source="hallway")
    start = env.observations()["state"][:, :3].copy()
    ended = [False, False]
    for _ in range(1000):
        o = env.step(np.tile(np.float32([0.8, 0.0, 0.0]), (2, 1)))
        for i in np.flatnonzero(o["done"]):
            ended[i] = True
            assert o["success"][i] == 1
            np.testing.assert_array_equal(o["state"][i, :3], start[i], "reset to the start")
        if all(ended):
            break
    assert all(ended), "driving down the hallway ends both episodes"
    recs = env.take_records()
    assert sorted(r["env"] for r in recs) == [0, 1] and all(r["success"] for r in recs)
    assert env.take_records() == []


def test_bad_inputs_raise():
    env = ds.BatchEnv(2, 0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 3), np.float32))
    with pytest.raises(ValueError, match="contiguous"):
        env.step(np.zeros((2, 6), np.float32)[:, ::2])
    with pytest.raises(TypeError):
        env.step(np.zeros((2, 3), np.float64))
    with pytest.raises(ValueError, match="unknown scenario"):
        ds.BatchEnv(1, 0, source="nowhere")
    with pytest.raises(ValueError, match="envs"):
        ds.BatchEnv(0, 0)
    with pytest.raises(ValueError, match="envs"):
        ds.BatchEnv(10**12, 0)
    with pytest.raises(ValueError, match="dt"):
        ds.BatchEnv(1, 0, dt=2.0)
    with pytest.raises(ValueError, match="dt"):
        ds.BatchEnv(1, 0, dt=0.0)
    with pytest.raises(ValueError, match="density"):
        ds.BatchEnv(1, 0, density=5.0)
    with pytest.raises(ValueError, match="density"):
        env.set_density(-0.1)
    with pytest.raises(ValueError, match="No such file"):
        ds.BatchEnv(1, 0, file=str(ROOT / "no-such.yaml"))


def test_scenario_files_load(tmp_path):
    env = ds.BatchEnv(1, 3, file=str(ROOT / "tools/sim/scenarios/rooms.yaml"))
    assert env.scenario(0)["name"] == "rooms"
    # The same image through a map_server YAML in trinary mode: 1 m walls,
    # the floor exactly at 0.
    (tmp_path / "rooms.pgm").write_bytes((ROOT / "tools/sim/scenarios/rooms.pgm").read_bytes())
    f = tmp_path / "map.yaml"
    f.write_text(
        "image: rooms.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
    )
    h = ds.BatchEnv(1, 3, file=str(f)).scenario(0)["heights"]
    assert set(np.unique(h)) == {0.0, 1.0}
    f.write_text(f.read_text().replace("trinary", "ternary"))
    with pytest.raises(ValueError, match="'mode'"):
        ds.BatchEnv(1, 3, file=str(f))


def test_follower_commands_reach_the_goals():
    env = ds.BatchEnv(4, 2, density=0.2)
    c = env.follower_commands()
    assert c.shape == (4, 3) and c.dtype == np.float32 and c.flags.c_contiguous
    np.testing.assert_array_equal(c, env.follower_commands(), "same pose, same command")
    assert (c[:, 1] == 0).all(), "the baseline does not strafe"
    for _ in range(1200):
        env.step(env.follower_commands())
    recs = env.take_records()
    assert {r["env"] for r in recs} == {0, 1, 2, 3}, "every environment reset, new plans"
    wins = sum(r["success"] for r in recs)
    assert wins >= 0.8 * len(recs), recs
    # Maze Hard, behind two walls: the baseline gets there within the limit.
    env = ds.BatchEnv(1, 0, source="maze-hard")
    for _ in range(1000):
        o = env.step(env.follower_commands())
        if o["done"][0]:
            break
    assert o["done"][0] == 1 and o["success"][0] == 1


def test_episode_settings_kwargs_ranges_and_precedence(tmp_path):
    cfg = ds.BatchEnv(1, 0).episode_config()
    assert cfg["time_limit"] == ds.TIME_LIMIT_S == 20.0
    assert abs(cfg["success_radius"] - ds.SUCCESS_RADIUS) < 1e-7
    assert len(cfg["footprint"]) == 2 and len(cfg["max_speed"]) == 3
    assert set(ds.SETTING_RANGES) >= {"time_limit", "success_radius", "tau_lin", "max_speed[2]"}
    # A 1 s limit: standing still, the episode ends after 51 steps of 0.02 s
    # (the f32 sum of 50 steps falls just short of 1 s).
    env = ds.BatchEnv(1, 0, source="hallway", time_limit=1.0)
    ends = [k for k in range(120) if env.step(np.zeros((1, 3), np.float32))["done"][0]]
    assert ends == [50, 101]
    # A slower robot.
    env = ds.BatchEnv(1, 0, source="hallway", max_speed=(0.3, 0.3, 1.0), tau_lin=0.0)
    for _ in range(20):
        o = env.step(np.float32([[1.0, 0.0, 0.0]]))
    assert 0.25 < o["state"][0, 3] <= 0.3 * 1.05
    # Out of range: ValueError naming the key and the range.
    for kw, msg in [
        ({"time_limit": 700.0}, r"time_limit = 700 is outside \(0, 600\] s"),
        ({"time_limit": 0.0}, "time_limit"),
        ({"success_radius": 0.01}, r"success_radius = 0.01 is outside \[0.05, 5\] m"),
        ({"footprint": (3.0, 0.3)}, r"footprint\[0\]"),
        ({"max_speed": (1.0, 1.0, 9.0)}, r"max_speed\[2\]"),
        ({"noise_rel": float("nan")}, "noise_rel"),
        ({"obstacle_height": 2.0}, "obstacle_height"),
    ]:
        with pytest.raises(ValueError, match=msg):
            ds.BatchEnv(1, 0, **kw)
    with pytest.raises(ValueError, match="for this robot"):
        ds.BatchEnv(1, 0, source="hallway", footprint=(0.9, 0.6))
    # A scenario file's settings are defaults; explicit kwargs override them.
    (tmp_path / "rooms.pgm").write_bytes((ROOT / "tools/sim/scenarios/rooms.pgm").read_bytes())
    base = (ROOT / "tools/sim/scenarios/rooms.yaml").read_text()
    f = tmp_path / "r.yaml"
    f.write_text(base + "time_limit: 5\nsuccess_radius: 0.6\nrobot: {tau_lin: 0.2}\n")
    cfg = ds.BatchEnv(1, 3, file=str(f)).episode_config()
    assert (cfg["time_limit"], cfg["tau_lin"]) == (5.0, np.float32(0.2))
    assert abs(cfg["success_radius"] - 0.6) < 1e-7
    cfg = ds.BatchEnv(1, 3, file=str(f), time_limit=7.0).episode_config()
    assert cfg["time_limit"] == 7.0 and abs(cfg["success_radius"] - 0.6) < 1e-7
    f.write_text(base + "time_limit: 5000\n")
    with pytest.raises(ValueError, match="'time_limit'"):
        ds.BatchEnv(1, 3, file=str(f))
