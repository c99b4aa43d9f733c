"""`ezreal replay FILE`: publish a recording's streams on the bus again.

Timed (default): every message at its original receive-time offset (--rate 2: twice as fast),
--loop to start over at the end. Lockstep (--lockstep): frame k+1 (a camera image and everything
recorded up to the next one) only after the live system answered frame k (a cmd_vel with that
seq), so camera, odometry and camera model from a recording drive a live perception, memory and
planner exactly as the simulator did; e.g.

  ezreal replay run.mcap --lockstep --only camera/rgb,camera/depth,camera/info,odom,clock,goal

In lockstep the answer stream (--answer-stream, cmd_vel) is never replayed: the answers must come
from the live system, and recorded velocity commands must not reach a live base. It is left out
of every stream by itself, and naming it in --only is an error.

The payloads are the recorded bytes, in recorded order, every stream at one priority with blocking
congestion control (so nothing recorded is dropped or overtaken). --only / --exclude pick streams.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

from ezreal.argtypes import positive, seconds, seconds_or_zero
from ezreal.commands.record import stream_list
from ezreal.common import UsageError, add_bus_arguments, client_session


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="publish a recording's streams again (timed, or lockstep with a live system)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="an MCAP file written by `ezreal record`")
    add_bus_arguments(p)
    p.add_argument("--only", type=stream_list, action="extend", default=None, metavar="S[,S...]",
                   help="replay only these streams (comma-separated, repeatable)")
    p.add_argument("--exclude", type=stream_list, action="extend", default=None, metavar="S[,S...]",
                   help="leave these streams out (comma-separated, repeatable)")
    p.add_argument("--rate", type=positive, default=1.0, help="speed factor of timed replay (default %(default)s)")
    p.add_argument("--loop", action="store_true", help="timed replay: start over at the end until Ctrl-C")
    p.add_argument("--lockstep", action="store_true",
                   help="publish frame k+1 only after the live answer to frame k (cmd_vel with seq k)")
    p.add_argument("--frame-stream", default="camera/rgb", type=lambda v: stream_list(v)[0],
                   help="lockstep: the stream whose messages start a frame (default %(default)s)")
    p.add_argument("--answer-stream", default="cmd_vel", type=lambda v: stream_list(v)[0],
                   help="lockstep: the live stream that answers a frame by its seq (default %(default)s)")
    p.add_argument("--answer-timeout", type=seconds, default=20.0, metavar="S",
                   help="lockstep: go on after S seconds without an answer (default %(default)s)")
    p.add_argument("--subscriber-wait", type=seconds_or_zero, default=10.0, metavar="S",
                   help="wait up to S seconds for a subscriber of each replayed stream first (0: do not wait; "
                        "default %(default)s)")
    p.set_defaults(func=_replay)


def _replay(args: argparse.Namespace) -> int:
    from ezreal.recording.player import Player
    from ezreal.recording.reader import RecordingError, read_all
    from ezreal.recording.schedule import lockstep_plan, select, timed_plan

    if args.loop and args.lockstep:
        raise UsageError("--loop and --lockstep do not go together (a lockstep replay ends with its last frame)")
    if args.lockstep and args.only and args.answer_stream in args.only:
        raise UsageError(f"--lockstep: --only {args.answer_stream} names the answer stream; its answers must come "
                         f"from the live system (a replayed one would answer every frame itself)")
    if not args.file.is_file():
        raise UsageError(f"{args.file}: no such file")
    try:
        messages, scan = read_all(args.file)
    except RecordingError as exc:
        raise UsageError(str(exc)) from None
    chosen = select(messages, args.only, args.exclude)
    if args.lockstep:
        kept = [m for m in chosen if m.stream != args.answer_stream]
        if len(kept) < len(chosen):
            print(f"ezreal replay: --lockstep: leaving out the {len(chosen) - len(kept)} recorded "
                  f"{args.answer_stream} messages (the answers come from the live system)", file=sys.stderr)
        chosen = kept
    if not chosen:
        raise UsageError(f"{args.file}: no message of the chosen streams (it holds "
                         f"{', '.join(sorted({m.stream for m in messages})) or 'none'})")
    streams = {m.stream for m in chosen}
    if not scan.complete:
        print(f"ezreal replay: {args.file} was not finished; replaying its {len(messages)} messages up to the "
              f"last chunk", file=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with client_session(args) as session:
        player = Player(session, args.robot)
        try:
            missing = player.wait_subscribers(streams, args.subscriber_wait)
            if missing:
                print(f"ezreal replay: no subscriber yet for {', '.join(missing)}; publishing anyway",
                      file=sys.stderr)
            if args.lockstep:
                plan = lockstep_plan(chosen, args.frame_stream)
                if not plan.frames:
                    raise UsageError(f"--lockstep: no {args.frame_stream} message among the chosen streams")
                player.play_lockstep(plan, stop, answer_stream=args.answer_stream, timeout_s=args.answer_timeout)
                st = player.stats
                print(f"replayed {st.frames} frames ({st.published} messages) in lockstep: {st.answered} answered, "
                      f"{st.timeouts} timeouts, {st.resends} re-sends", file=sys.stderr)
                return 0 if st.timeouts == 0 else 1
            plan = timed_plan(chosen, args.rate)
            while not stop.is_set():
                player.play_timed(plan, stop)
                if not args.loop:
                    break
        finally:
            player.close()
    print(f"replayed {player.stats.published} messages of {len(streams)} streams", file=sys.stderr)
    return 0
