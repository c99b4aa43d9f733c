"""`ezreal up` with the robot profile (config/deploy/robot.json5) on no hardware: the Scout-Mini over a
virtual CAN bus with its protocol emulator, the camera service on a folder of simulator renderings.
All five roles come up, the planner drives the emulated base, and a camera that vanishes (its folder
renamed) stops the base and comes back when the folder does.

The figures (time to a zero command and to standstill after the loss, time to the first frame after
the return) are printed; the planner's perception-outage policy decides the first two (hold after
2 s: services/planner), the camera's re-open backoff (at most camera.node.reopen_backoff_max_s) the
third.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from shared.testing import free_port, wait_for

REPO = Path(__file__).resolve().parent.parent
ROBOT = "camtest"


def _ezreal(*args: str, timeout: float = 200) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ezreal.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=dict(os.environ, LP_NUM_THREADS="1"))


def _profile(tmp_path: Path, endpoint: str, frames: Path) -> Path:
    """The shipped robot profile with the hardware swapped for the emulator and a folder."""
    from ezreal.ops.supervisor import load_profile

    prof = load_profile("robot")
    assert set(prof.services) == {"base_driver", "camera", "perception", "memory", "planner"}
    data = prof.model_dump()
    data.update(robot=ROBOT, router_endpoint=endpoint, run_dir=str(tmp_path / "run"))
    svc = data["services"]
    svc["base_driver"]["args"] = [*svc["base_driver"]["args"], "--can-interface", "virtual", "--emulate"]
    svc["camera"]["args"] = ["--source", "folder", "--folder", str(frames),
                             "--set", "camera.node.reopen_backoff_max_s=1.0"]
    svc["memory"]["args"] = ["--state-dir", str(tmp_path / "memory")]
    path = tmp_path / "robot-emulated.json5"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.slow
@pytest.mark.timeout(500)
def test_robot_profile_drives_the_emulated_base_from_the_camera_service(tmp_path):
    from shared import messages as m
    from shared.bus import Bus, open_session, zenoh_config
    from shared.health import HealthCounters

    frames = tmp_path / "frames"
    snap = _ezreal("sim", "snapshot", "--seed", "1", "--distance", "60", "--out", str(frames / "0000"))
    assert snap.returncode == 0, snap.stderr
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    profile = _profile(tmp_path, endpoint, frames)
    up = _ezreal("up", "--profile", str(profile), "--timeout", "180", timeout=240)
    events: list[tuple[float, str, object]] = []
    lock = threading.Lock()
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        st = _ezreal("status", "--json", "--robot", ROBOT, "--connect", endpoint)
        roles = {(s["role"], s["impl"]) for s in json.loads(st.stdout)["services"]}
        assert {r for r, _ in roles} == {"router", "base_driver", "camera", "perception", "memory", "planner"}
        assert ("camera", "folder") in roles and ("base_driver", "scout") in roles

        with open_session(zenoh_config("robot", connect=[endpoint])) as session:
            bus = Bus(session, ROBOT, HealthCounters("probe", "test"))

            def add(stream: str):
                def on(msg: object) -> None:
                    with lock:
                        events.append((time.monotonic(), stream, msg))
                return on

            for stream in ("cmd_vel", "odom", "camera/rgb"):
                bus.subscribe(stream, depth=4096, on_message=add(stream))
            goal = bus.publisher("goal")

            def moving_since(t: float) -> list:
                with lock:
                    return [msg for at, s, msg in events if s == "cmd_vel" and at > t and msg.linear > 0.1]

            t_goal = time.monotonic()
            assert wait_for(lambda: (goal.put(m.Goal(prompt="the water tower")), bool(moving_since(t_goal)))[1],
                            60, interval=0.5), "the planner never commanded the base forward"
            time.sleep(2.0)
            with lock:
                odom = [msg for _, s, msg in events if s == "odom"]
            (x0, y0, _), (x1, y1, _) = odom[0].pose.position, odom[-1].pose.position
            assert math.hypot(x1 - x0, y1 - y0) > 0.5, "odometry did not move"

            t_unplug = time.monotonic()
            (frames).rename(tmp_path / "unplugged")
            time.sleep(5.0)
            t_replug = time.monotonic()
            (tmp_path / "unplugged").rename(frames)
            assert wait_for(lambda: bool(moving_since(t_replug + 0.5)), 30, interval=0.2), "no motion after replug"
            bus.close()
        with lock:
            ev = list(events)
    finally:
        down = _ezreal("down", "--profile", str(profile), timeout=60)
        assert down.returncode == 0, down.stdout + down.stderr

    rgb_times = [t for t, s, _ in ev if s == "camera/rgb"]
    last_frame = max(t for t in rgb_times if t < t_replug) - t_unplug
    back = min(t for t in rgb_times if t > t_replug) - t_replug
    zero = next(t for t, s, msg in ev if s == "cmd_vel" and t > t_unplug and msg.linear == 0 and msg.angular == 0)
    rest = next(t for t, s, msg in ev if s == "odom" and t > t_unplug and abs(msg.linear) < 0.01)
    print(f"\ncamera loss: last frame {last_frame * 1000:.0f} ms after the unplug; planner zero command after "
          f"{zero - t_unplug:.2f} s; base at rest after {rest - t_unplug:.2f} s; first frame "
          f"{back:.2f} s after the replug")
    assert last_frame < 0.15            # no frame once the source is gone (one 10 Hz period at most)
    # The planner's camera-loss rule (node.camera_lost_stop_s = 0.25 s; before it, the perception
    # outage policy held the robot only after 2 s: 2.38 s to zero, 2.90 s to rest, measured here),
    # plus a control cycle and this loaded machine's scheduling.
    assert zero - t_unplug < 0.6
    assert rest - t_unplug < 1.2        # and the base stops (stop deceleration 2.5 m/s^2 from 1 m/s)
    assert back < 2.5                   # re-opened within the backoff (1 s here) plus a frame
