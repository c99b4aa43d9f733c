"""`ezreal view`: a Rerun picture of a live bus or of a recording (issue 15 item 3).

Pure parts beside thin I/O, each module one job:

1. heat.py   saliency scores -> colours on one absolute scale (0 -> bottom of the map, 1 -> top,
             clipped), and its colour bar: the same score looks the same on every frame, unlike a
             min-max rescale where 0.13 on a dull frame looks like 0.98 on a bright one;
2. scene.py  one decoded bus message -> the Rerun log calls it becomes (entity path, archetype) and
             the times to log them at; keeps only what a picture needs across messages (the
             robot's trail, the sightings, the last behaviour state);
3. sink.py   where the log calls go (an .rrd file, the web viewer, a native viewer) with Rerun's
             analytics off first, and the two sources: an MCAP file (ezreal.recording.reader) or
             the live bus (one subscriber on ezreal/<robot>/**).

rerun-sdk is an optional extra (`pip install 'ezreal[view]'`): only sink.py and scene.py import it.
"""
