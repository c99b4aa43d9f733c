"""`ezreal up / status / swap / down` on the simulated stack, as a user would run them."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time

import pytest

from shared.testing import free_port


def _ezreal(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ezreal.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except OSError:
        return False
    try:  # a zombie still answers kill(0): look at its state
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_up_status_swap_down(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--profile", "sim", "--robot", "uptest", "--router-endpoint", endpoint]
    up = _ezreal("up", *common, "--run-dir", str(tmp_path), "--timeout", "150")
    status_file = tmp_path / "uptest" / "supervisor.json"
    try:
        assert up.returncode == 0, up.stdout + up.stderr
        st = _ezreal("status", "--json", "--robot", "uptest", "--connect", endpoint)
        roles = {(s["role"], s["impl"]) for s in json.loads(st.stdout)["services"]}
        assert {r for r, _ in roles} == {"router", "base_driver", "perception", "memory", "planner"}
        assert ("memory", "fused") in roles
        before = json.loads(status_file.read_text())["services"]

        swap = _ezreal("swap", "memory", "fixed-heading", *common, timeout=120)
        assert swap.returncode == 0, swap.stdout + swap.stderr
        echo = _ezreal("topic", "echo", "memory/heading", "--json", "--count", "3", "--timeout", "30",
                       "--robot", "uptest", "--connect", endpoint, timeout=60)
        assert echo.returncode == 0, echo.stderr
        assert {json.loads(line)["impl"] for line in echo.stdout.splitlines()} == {"fixed-heading"}
        st = _ezreal("status", "--json", "--robot", "uptest", "--connect", endpoint)
        roles = {(s["role"], s["impl"]) for s in json.loads(st.stdout)["services"]}
        assert ("memory", "fixed-heading") in roles and ("memory", "fused") not in roles
        after = json.loads(status_file.read_text())["services"]
        # the rest kept running through the swap: same processes
        for name in ("router", "base_driver", "perception", "planner"):
            assert after[name]["pid"] == before[name]["pid"] and after[name]["running"]
        odom = _ezreal("topic", "echo", "odom", "--json", "--count", "1", "--timeout", "20",
                       "--robot", "uptest", "--connect", endpoint, timeout=40)
        assert odom.returncode == 0
    finally:
        down = _ezreal("down", "--profile", "sim", "--robot", "uptest", "--run-dir", str(tmp_path))
        time.sleep(0.5)
    assert down.returncode == 0, down.stderr
    pids = [s["pid"] for s in json.loads(status_file.read_text())["services"].values()]
    assert not [p for p in pids if _pid_alive(p)], "processes left behind after ezreal down"
    assert not (tmp_path / "uptest" / "supervisor.pid").exists()


def test_the_default_sim_profile_names_the_worlds_own_target_and_prompt_target_choose_one():
    """`ezreal up --profile sim` published "a red water tower" in a world whose target is the library
    (issue 12): the robot searched for something that was not there."""
    import argparse

    from ezreal.commands.up import _profile
    from shared.config import ConfigError

    def args(**kw):
        return argparse.Namespace(profile="sim", robot=None, router_endpoint=None, run_dir=None, config=None,
                                  prompt=kw.get("prompt"), target=kw.get("target"))

    driver = _profile(args()).services["base_driver"].args
    assert driver[driver.index("--goal-prompt") + 1] == "auto"
    driver = _profile(args(prompt="the statue", target="statue")).services["base_driver"].args
    assert driver[driver.index("--goal-prompt") + 1] == "the statue"
    assert driver[driver.index("--target") + 1] == "statue"
    assert driver.count("--goal-prompt") == 1
    with pytest.raises(ConfigError, match="--target 'tower'"):
        _profile(args(target="tower"))
    with pytest.raises(ConfigError, match="no simulated driver"):
        _profile(argparse.Namespace(**{**vars(args(prompt="x")), "profile": "robot"}))


# --- swaps that check first and roll back; crash loops in `ezreal status` (issue 13) --------------

def _sim_supervisor(tmp_path, **services):
    from ezreal.ops.supervisor import Supervisor, load_profile

    prof = load_profile("sim", {"run_dir": str(tmp_path)})
    for name, args in services.items():
        prof.services[name].args = args
    return Supervisor(prof)


def test_swap_is_checked_before_anything_stops(tmp_path):
    from ezreal.ops.supervisor import SwapRejected

    sup = _sim_supervisor(tmp_path)
    assert sup.check_swap("memory", "latest") == "memory"
    for role, impl, message in (
            ("memory", "nosuch", r"unknown implementation 'nosuch' for memory \(known: fixed-heading, fused, latest\)"),
            ("planner", "fused", r"unknown implementation 'fused' for planner \(known: default\)"),
            ("planner", "default", r"nothing to swap to"),
            ("perception", "latest", r"known: dense, pyramid, whole-image")):
        with pytest.raises(SwapRejected, match=message):
            sup.check_swap(role, impl)
    # the profile's own arguments are checked with the new implementation, before the old one stops
    sup = _sim_supervisor(tmp_path, memory=["--state-dir", str(tmp_path), "--frobnicate"])
    with pytest.raises(SwapRejected, match="unrecognized arguments: --frobnicate"):
        sup.check_swap("memory", "latest")
    sup = _sim_supervisor(tmp_path, memory=["--set", "memory.nosuch=1"])
    with pytest.raises(SwapRejected, match=r"config field memory\.nosuch: unknown key"):
        sup.check_swap("memory", "latest")
    assert not sup.launcher.services  # nothing was started or stopped


def _status(endpoint: str, robot: str, *extra: str) -> subprocess.CompletedProcess:
    return _ezreal("status", "--json", "--robot", robot, "--connect", endpoint, "--wait", "10", *extra, timeout=60)


def _supervised(status_file) -> dict:
    try:
        return json.loads(status_file.read_text())["services"]
    except (OSError, ValueError):
        return {}


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_swap_rolls_back_and_status_shows_a_crash_loop(tmp_path):
    """`ezreal swap memory nosuch` stopped the working memory, then crash-looped the bad one; the old
    one never came back and `ezreal status` dropped the role (issue 13)."""
    import signal

    from shared.testing import wait_for

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = "swaptest"
    profile = tmp_path / "swaptest.json5"
    profile.write_text(json.dumps({
        "robot": robot, "zenoh_profile": "sim", "router_endpoint": endpoint, "clock": "wall",
        "services": {
            "memory": {"role": "memory", "impl": "fused", "args": ["--state-dir", str(tmp_path / "memory")]},
            # a bad value (keys are fine): it starts, fails its configuration, exits 2, again and again
            "planner": {"role": "planner", "args": ["--set", "planner.follower.max_linear=-1"]},
        },
        "restart": {"backoff_initial_s": 0.2, "backoff_max_s": 1.0, "healthy_after_s": 30.0, "grace_s": 3.0,
                    "alive_timeout_s": 60.0},
        "run_dir": str(tmp_path),
    }))
    status_file = tmp_path / robot / "supervisor.json"
    sup = subprocess.Popen([sys.executable, "-m", "ezreal.cli", "supervise", "--profile", str(profile)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    swap = ["--profile", str(profile)]
    try:
        assert wait_for(lambda: _supervised(status_file).get("memory", {}).get("state") == "running", 60)
        assert wait_for(lambda: _ezreal("status", "--role", "memory", "--robot", robot, "--connect", endpoint,
                                        "--wait", "10", timeout=60).returncode == 0, 90, interval=1.0)
        assert wait_for(lambda: _supervised(status_file).get("planner", {}).get("restarts", 0) >= 2, 90)
        st = json.loads(_status(endpoint, robot).stdout)
        planner = [d for d in st["down"] if d["role"] == "planner"]
        assert planner and planner[0]["state"] == "crash-looping", st["down"]
        assert planner[0]["restarts"] >= 2 and planner[0]["last_exit"] == 2
        assert _status(endpoint, robot, "--role", "planner").returncode == 1
        table = _ezreal("status", "--robot", robot, "--connect", endpoint, "--wait", "10", timeout=60).stdout
        assert re.search(r"^planner\s+-\s+crash-looping\s+\d+", table, re.M), table
        pid = _supervised(status_file)["memory"]["pid"]

        # an unknown implementation: refused, nothing stopped
        bad = _ezreal("swap", "memory", "nosuch", *swap, timeout=60)
        assert bad.returncode == 2 and "known: fixed-heading, fused, latest" in bad.stderr, bad.stderr
        assert _supervised(status_file)["memory"]["pid"] == pid

        # one that does not report alive in time: stopped, and the old one started again
        t0 = time.monotonic()
        failed = _ezreal("swap", "memory", "latest", "--timeout", "0.3", *swap, timeout=120)
        assert failed.returncode == 1 and "rolled back to memory/fused" in failed.stderr, failed.stderr
        assert time.monotonic() - t0 < 60
        assert wait_for(lambda: _supervised(status_file)["memory"].get("impl") == "fused", 10)
        alive = json.loads(_status(endpoint, robot, "--role", "memory").stdout)["services"]
        assert [(s["role"], s["impl"]) for s in alive] == [("memory", "fused")]

        # a good one: done as soon as it is alive, not when the CLI's time runs out
        t0 = time.monotonic()
        ok = _ezreal("swap", "memory", "latest", *swap, timeout=120)
        took = time.monotonic() - t0
        assert ok.returncode == 0 and "memory: fused -> latest" in ok.stdout, ok.stderr
        assert took < 60, took
        alive = json.loads(_status(endpoint, robot, "--role", "memory").stdout)["services"]
        assert [(s["role"], s["impl"]) for s in alive] == [("memory", "latest")]
    finally:
        os.killpg(sup.pid, signal.SIGTERM)
        try:
            sup.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(sup.pid, signal.SIGKILL)
    pids = [s["pid"] for s in _supervised(status_file).values() if s.get("pid")]
    assert not [p for p in pids if _pid_alive(p)], "processes left behind"
