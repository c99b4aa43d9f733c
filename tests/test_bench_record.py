"""`ezreal bench record` prints its figures: size per sim minute, recorder CPU, latency ratio."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_bench_record_prints_size_cpu_and_latency_ratio(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "ezreal.cli", "bench", "record", "--sim-seconds", "0.5",
                           "--phase-s", "1.5", "--rounds", "1", "--json", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    f = json.loads(proc.stdout)
    assert f["size"]["episode_frames"] == 6
    by = f["size"]["by_stream_mb_per_sim_min"]
    assert by["camera/depth"] > by["odom"] > 0 and f["size"]["file_mb_per_sim_min"] > 0
    assert 0 < f["recorder_cpu_pct_of_one_core"] < 100 and f["recorder_dropped"] == 0
    for k in ("big_ms", "small_ms"):
        assert f["latency_ms"]["with"][k]["n"] > 0 and f["latency_ms"]["without"][k]["n"] > 0
        assert f["latency_ratio_with_over_without"][k]["p50"] > 0
    assert (tmp_path / "phase0.mcap").stat().st_size > 0


def test_procstat_reads_this_process_and_ranks_like_the_benches_did():
    import os

    from ezreal.ops.procstat import cpu_seconds, nearest_rank

    t0 = cpu_seconds(os.getpid())
    sum(i * i for i in range(200_000))
    assert cpu_seconds(os.getpid()) >= t0 > 0
    assert nearest_rank([5.0, 1.0, 3.0, 2.0, 4.0], 0.95) == 5.0 and nearest_rank([1.0, 2.0], 0.5) == 2.0
    assert nearest_rank([], 0.5) != nearest_rank([], 0.5)  # NaN
