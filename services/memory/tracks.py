"""Tracks: runs of visible observations, the unit in which memory trusts or distrusts a sighting.

Why: a keyframe's descriptor is the reference that later re-identifies the target (§7), and its
direction and pose steer the robot (§6, §8). A sighting that is not the target (a look-alike, or the
anchor sliding onto an occluder) must therefore not enter memory before it is verified, and it must
be possible to throw ALL of it away at once. A track is that unit.

Rule (sim time = the message stamps): a visible observation continues the current track iff

    t - t_last < gap_s   and   |wrap(b - b_last)| <= bearing_jump_deg

where t_last, b_last are the stamp and world bearing of the track's previous visible observation.
Otherwise it starts a new track (its first observation's stamp is the track's `start`, the frozen
reference time of re-ID: the reference holds only keyframes stamped strictly before it).

"partial" and "occluded" observations neither start nor extend a track, and do not break it either:
only the time between visible observations counts. A target flickering visible / partial while the
robot approaches stays one track (breaking on partial would cut one sighting into many, each to be
verified again), while a real occlusion longer than gap_s ends it. What a visibility gap does not
catch, a jump of the anchor's bearing does; a slow slide of the anchor within bearing_jump_deg per
frame stays one track (re-ID of the next track is then the only guard).

A track's status says what its keyframes are: "committed" (part of the window), "provisional" (kept
aside until re-ID decides), "rejected" (a settle query said not-target: what it had is dropped, and
its later candidates are not admitted). Pure: dataclasses in, dataclasses out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from services.memory.config import TrackParams
from shared.geometry import angle_diff

TrackStatus = Literal["committed", "provisional", "rejected"]
STATUSES: tuple[TrackStatus, ...] = ("committed", "provisional", "rejected")


@dataclass(frozen=True)
class Track:
    start: float  # stamp of the track's first visible observation
    last_stamp: float  # stamp of its newest visible observation
    last_bearing: float  # world bearing (rad) of its newest visible observation
    status: TrackStatus = "committed"

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"track status {self.status!r} is not one of {STATUSES}")
        if not all(math.isfinite(v) for v in (self.start, self.last_stamp, self.last_bearing)):
            raise ValueError("track stamps and bearing must be finite")

    @property
    def verified(self) -> bool:
        """Its keyframes belong to the window (the others are kept aside or were dropped)."""
        return self.status == "committed"


def breaks(track: Track | None, stamp: float, bearing: float, params: TrackParams) -> str | None:
    """Why a visible observation (stamp, world bearing) does not continue `track`; None if it does."""
    if track is None:
        return "no track yet"
    dt = stamp - track.last_stamp
    if dt >= params.gap_s:
        return f"{dt:.2f} s since the last visible frame (gap_s {params.gap_s})"
    jump = abs(angle_diff(bearing, track.last_bearing))
    if jump > params.bearing_jump_rad:
        return f"bearing jumped {math.degrees(jump):.1f} deg (bearing_jump_deg {params.bearing_jump_deg})"
    return None


def start(stamp: float, bearing: float, status: TrackStatus) -> Track:
    return Track(start=stamp, last_stamp=stamp, last_bearing=bearing, status=status)


def extend(track: Track, stamp: float, bearing: float) -> Track:
    return replace(track, last_stamp=stamp, last_bearing=bearing)


def with_status(track: Track, status: TrackStatus) -> Track:
    return replace(track, status=status)


def same_start(a: float, b: float, tolerance_s: float) -> bool:
    """Does a settle query's reference_before name the track that began at b?"""
    return abs(a - b) <= tolerance_s
