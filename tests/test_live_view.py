"""The live viewer (issue 19, section 4): `--meshcat` streams the run to Drake's Meshcat server
while it goes, on localhost only, with its URL on stderr; a browser connected to it receives the
tip's poses during the run; the run is the same run with the view; bad options, a bad plan and
Ctrl-C end in one line. Only loopback addresses are ever contacted."""

import base64
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from planner.bundled import DEFAULT_PROBE
from planner.probe import load_probe
from sting_sim.cli import main
from tests.conftest import ROOT

PROBE = load_probe(DEFAULT_PROBE)
URL = re.compile(r"^sting-sim: meshcat: http://localhost:(\d+) \(the run streams there")


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory):
    out = tmp_path_factory.mktemp("live_plan")
    assert main(["plan", "--scenario", "default", "--theta-range=-1.63:-1.57:4", "--out", str(out)]) == 0
    return out / "plan.json"


def listening_addresses(port: int) -> set[str]:
    """The local addresses (hex, as /proc/net/tcp{,6} write them) of the sockets listening on `port`."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.split(":")
            if state == "0A" and int(hex_port, 16) == port:  # 0A: LISTEN
                found.add(address)
    return found


LOOPBACK = {"0100007F", "00000000000000000000000001000000"}  # 127.0.0.1, ::1


class BrowserStandIn(threading.Thread):
    """What a browser's Meshcat page does, over the loopback interface only: open the websocket and
    read the scene's messages (msgpack) until the server closes."""

    def __init__(self, port: int, msgpack):
        super().__init__(daemon=True)
        self.port, self.msgpack, self.messages = port, msgpack, []

    def run(self) -> None:
        msgpack = self.msgpack
        with socket.create_connection(("127.0.0.1", self.port), timeout=60) as s:
            key = base64.b64encode(os.urandom(16)).decode()
            s.sendall(f"GET / HTTP/1.1\r\nHost: localhost:{self.port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                      f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
            reader = s.makefile("rb")
            while reader.readline() not in (b"\r\n", b""):  # the 101 Switching Protocols header
                pass
            while (head := reader.read(2)) and len(head) == 2:
                size = head[1] & 0x7F
                size = int.from_bytes(reader.read({126: 2, 127: 8}[size]), "big") if size >= 126 else size
                payload = reader.read(size)
                if head[0] & 0x0F == 2:  # a binary frame: one Meshcat message
                    self.messages.append(msgpack.unpackb(payload, raw=False, strict_map_key=False))
                elif head[0] & 0x0F == 8:  # close
                    return

    def tip_poses(self) -> list:
        return [m["matrix"] for m in self.messages if m.get("type") == "set_transform" and m.get("path") == "/tip"]


def test_a_live_run_streams_the_tip_to_a_browser_on_localhost_while_it_goes(plan_json, tmp_path):
    msgpack = pytest.importorskip("msgpack")  # installed with the test extra's dask
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "simulate", "--plan", str(plan_json), "--meshcat",
                             "--speed", "5", "--realtime-rate", "8", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stderr.readline()
    match = URL.match(line)
    assert match, line + proc.stderr.read()
    port = int(match.group(1))
    assert listening_addresses(port) and listening_addresses(port) <= LOOPBACK
    browser = BrowserStandIn(port, msgpack)
    browser.start()
    stdout, stderr = proc.communicate(timeout=120)
    browser.join(timeout=30)
    assert proc.returncode == 0 and "PASSED" in stdout and stderr == "", stderr
    poses = browser.tip_poses()
    assert len({bytes(p) if isinstance(p, bytes) else tuple(p) for p in poses}) >= 3, len(poses)  # it moved live
    assert any(m.get("path", "").startswith("/trail/") for m in browser.messages)
    sim = json.loads((out / "sim.json").read_text())
    assert sim["metrics"]["passed"] and (out / "recording.html").stat().st_size > 10_000


def test_the_run_is_the_same_run_with_the_live_view(plan_json):
    import dataclasses

    from planner.planfile import read_plan
    from planner.riskmap import load_riskmap
    from sting_sim.diagram import Disturbances
    from sting_sim.live import LiveOptions, live_view_2d
    from sting_sim.run import RunConfig, simulate

    plan = read_plan(plan_json)
    riskmap = load_riskmap(plan.map_file)
    from planner.cspace import build_clearance_field

    field_ = build_clearance_field(riskmap, PROBE.clearance_mm)
    view = live_view_2d(LiveOptions(0.0), riskmap, field_, [], plan.sampled_xy,
                        (0.0, riskmap.grid.width_mm, 0.0, riskmap.grid.height_mm), PROBE.outer_diameter_mm)
    config, dist = RunConfig(speed=5.0), Disturbances(gain_error=0.2, noise_mm=0.5, delay_s=0.1, seed=4)
    without = simulate(plan.path, PROBE, riskmap.grid, config, dist)
    with_ = simulate(plan.path, PROBE, riskmap.grid, config, dist, live=view)
    for field in dataclasses.fields(without):
        a, b = getattr(without, field.name), getattr(with_, field.name)
        if field.name != "wall_s":
            assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b, field.name
    assert view.meshcat.HasPath("/tip") and view.meshcat.HasPath("/trail/0") and view.meshcat.HasPath("/map")
    assert listening_addresses(view.meshcat.port()) <= LOOPBACK


def test_simulate3d_streams_its_run_too(limit_plans, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate3d", "--plan", str(limit_plans[1]), "--meshcat", "--realtime-rate", "0", "--speed", "5",
                 "--out", str(out)]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert sum(bool(URL.match(line)) for line in lines) == 1 and "as fast as it runs" in lines[-1]
    assert (out / "sim3d.json").exists() and (out / "recording3d.html").stat().st_size > 10_000


@pytest.mark.parametrize("command", ["simulate", "simulate3d", "demo", "demo3d"])
@pytest.mark.parametrize("options, words", [
    (["--realtime-rate", "2"], "--realtime-rate paces the live view: it needs --meshcat"),
    (["--meshcat", "--realtime-rate", "-1"], "--realtime-rate must be 0 (as fast as it runs) or within [0.1, 1000]"),
    (["--meshcat", "--realtime-rate", "nan"], "--realtime-rate must be 0 (as fast as it runs) or within"),
    (["--meshcat", "--realtime-rate", "inf"], "--realtime-rate must be 0 (as fast as it runs) or within"),
    (["--meshcat", "--realtime-rate", "1e-300"], "times real time, got 1e-300"),
    (["--meshcat", "--realtime-rate", "1e300"], "times real time, got 1e+300"),
    (["--meshcat", "--realtime-rate", "x"], "argument --realtime-rate: invalid float value: 'x'"),
])
def test_bad_live_view_options_are_one_line_and_write_nothing(plan_json, limit_plans, tmp_path, capsys, command,
                                                              options, words):
    plan = {"simulate": ["--plan", str(plan_json)], "simulate3d": ["--plan", str(limit_plans[1])]}.get(command, [])
    assert exit_code([command, *plan, "--out", str(tmp_path / "o"), *options]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and re.match(r"sting-sim( \w+)?: error: ", err), err
    assert not (tmp_path / "o").exists()


def exit_code(argv) -> int:
    """main's exit code, also for argparse's errors (which exit)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_a_bad_plan_with_meshcat_is_one_line_before_any_server(tmp_path, capsys):
    (tmp_path / "p.json").write_text('{"schema": "sting-plan/1"}')
    assert main(["simulate", "--plan", str(tmp_path / "p.json"), "--meshcat", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("sting-sim: error: ") and "malformed plan" in err, err


def test_a_meshcat_that_cannot_start_is_one_line(plan_json, tmp_path, capsys, monkeypatch):
    import sting_sim.live

    def refuse(params):
        raise RuntimeError("Meshcat failed to open a websocket port.")

    monkeypatch.setattr(sting_sim.live, "Meshcat", refuse)
    assert main(["simulate", "--plan", str(plan_json), "--meshcat", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err == "sting-sim: error: --meshcat: Drake's Meshcat server cannot start: Meshcat failed to open a " \
                  "websocket port.\n"
    assert not (tmp_path / "o").exists()


def test_ctrl_c_during_a_live_run_is_one_line_exit_130_and_writes_nothing(plan_json, tmp_path):
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "sting_sim.cli", "simulate", "--plan", str(plan_json), "--meshcat",
                             "--speed", "5", "--realtime-rate", "8", "--out", str(out)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert URL.match(proc.stderr.readline())  # the server is up and the run about to go
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and stderr.strip() == "sting-sim: interrupted", stderr
    assert stdout == "" and not out.exists()


def test_the_recordings_meshcat_listens_on_localhost_only_too():
    from sting_sim.recording import quiet_meshcat

    meshcat = quiet_meshcat()
    assert listening_addresses(meshcat.port()) and listening_addresses(meshcat.port()) <= LOOPBACK
