"""`ezreal up / status / swap / down` on the simulated stack, as a user would run them."""

from __future__ import annotations

import json
import os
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
