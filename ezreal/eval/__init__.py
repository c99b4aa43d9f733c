"""Evaluation: running and scoring episodes and benchmarks (the numbers of docs/results*.md).

episode.py scores one episode from its log (success, SPL, collisions); episode_runner.py runs one
lockstep episode of the whole stack; world_view.py owns the world geometry an episode is scored
against; trajectory_plot.py draws a run; range_eval.py and nav_report.py turn benchmark records
into tables (stats.py: intervals); determinism.py, latency_join.py, figures.py, provenance.py are
their helpers. The `ezreal bench` modules (ezreal/bench/) and `ezreal demo` are thin over these.
"""
