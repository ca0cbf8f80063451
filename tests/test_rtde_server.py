"""The emulator's RTDE server against the real ur-rtde receive client, over loopback.

Both ends run as processes of their own: ur-rtde's constructors hold the GIL while they wait
for the controller, so a server in the test's own process would never answer.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections.abc import Iterator

import pytest

from sim.rtde_server import field_type, package
from sparkd.setup.config import Setup
from tests.support.ur import ur_controllers

# Every test here checks the emulator's RTDE server, not sparkd.
pytestmark = pytest.mark.emulator

CLIENT = textwrap.dedent(
    """
    import json, socket, sys, time
    import rtde_receive
    frozen_at, settled = None, None
    names = ["timestamp", "actual_q", "actual_qd", "actual_TCP_force", "safety_mode",
             "safety_status_bits", "runtime_state", "robot_mode"]
    r = rtde_receive.RTDEReceiveInterface(sys.argv[1], 500.0, names)
    first = r.getTimestamp()
    stamps = []
    watch_s, freeze_s = float(sys.argv[2]), float(sys.argv[3])
    end, freeze = time.monotonic() + watch_s, time.monotonic() + freeze_s
    while time.monotonic() < end:
        stamps.append(r.getTimestamp())
        if freeze_s and time.monotonic() > freeze:  # the fault port freezes the controller
            socket.create_connection((sys.argv[1], 30099)).sendall(b"freeze\\n")
            frozen_at, freeze_s = r.getTimestamp(), 0.0
        elif frozen_at is not None and settled is None and time.monotonic() > freeze + 0.25:
            settled = stamps[-1]  # well after the freeze took effect
        time.sleep(0.005)
    print(json.dumps({
        "q": r.getActualQ(), "qd": r.getActualQd(), "safety": r.getSafetyMode(),
        "runtime": r.getRuntimeState(), "mode": r.getRobotMode(), "first": first,
        "last": stamps[-1], "distinct": len(set(stamps)), "connected": r.isConnected(),
        "frozen_at": frozen_at, "settled": settled,
    }))
    """
)


@pytest.fixture
def controller(request) -> Iterator[str]:
    """Emulated controllers on loopback addresses of their own; the left arm's address."""
    with ur_controllers(*request.param):
        yield request.param[0]


def client(host: str, watch_s: float, freeze_s: float = 0.0) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", CLIENT, host, str(watch_s), str(freeze_s)],
        capture_output=True, text=True, timeout=30, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.mark.ur
@pytest.mark.parametrize("controller", [("127.0.0.42", "127.0.0.52")], indirect=True)
def test_the_unmodified_receive_client_connects_and_streams(controller: str, setup: Setup) -> None:
    got = client(controller, 0.3)
    start = setup.scene.arms[0].start_q_rad
    assert got["q"] == pytest.approx(start, abs=1e-6)
    assert got["qd"] == pytest.approx([0.0] * 6, abs=1e-6)
    # NORMAL, STOPPED (no control client has uploaded its program), RUNNING.
    assert (got["safety"], got["runtime"], got["mode"]) == (1, 1, 7)
    # 0.3 s of a 500 Hz stream: the controller clock moved on with it.
    assert 0.25 < got["last"] - got["first"] < 0.4 and got["distinct"] > 30


@pytest.mark.ur
@pytest.mark.parametrize("controller", [("127.0.0.43", "127.0.0.53")], indirect=True)
def test_a_frozen_controller_leaves_the_client_reading_the_last_package(controller: str) -> None:
    got = client(controller, 1.0, freeze_s=0.5)
    # The stream stopped; the client still says it is connected and serves the last package
    # forever: only a timestamp that stops advancing tells. (The freeze takes effect a few
    # packages after it was asked, later on a busy host.)
    assert got["connected"] is True
    assert got["last"] == got["settled"]
    assert 0.0 <= got["last"] - got["frozen_at"] < 0.1


def test_field_types_follow_ur_rtde_and_packages_carry_their_size() -> None:
    assert field_type("actual_q") == "VECTOR6D" and field_type("payload_cog") == "VECTOR3D"
    assert field_type("output_int_register_12") == "INT32"
    assert field_type("input_double_register_3") == "DOUBLE"
    assert field_type("joint_mode") == "VECTOR6INT32" and field_type("nonsense") == "NOT_FOUND"
    assert package("V", b"\x01") == b"\x00\x04V\x01"
