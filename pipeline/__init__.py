"""roadvib's command line and stage wiring: the only package that knows sim, features
and models."""

import os

# FFmpeg inside OpenCV prints its own lines (e.g. "moov atom not found") beside roadvib's one
# error line; at level 8 it prints only fatal ones. OpenCV reads this when it first opens a
# video with FFmpeg; a user's own setting wins (24 shows FFmpeg's warnings again).
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")
