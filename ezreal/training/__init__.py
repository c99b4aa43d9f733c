"""Offline training of the encoders on simulator renderings (`ezreal perception train`).

renderer.py draws and labels the frames (the only place the simulator is used), compact.py trains
the compact encoder, clip.py a small CLIP in Hugging Face format. The perception service loads
their weights and never imports this package.
"""
