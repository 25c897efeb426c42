"""roadvib's command line and stage wiring: the only package that knows sim, features
and models."""

import os

# FFmpeg inside OpenCV prints its own lines (e.g. "moov atom not found") beside roadvib's one
# error line; from level 8 up it prints only fatal ones. Read once, when cv2 is imported: a
# user's own setting wins.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")
