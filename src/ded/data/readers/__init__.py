"""The readers of trajectory files: each returns ``Recording``s (rows sorted by vehicle and frame, metres).

``ngsim`` reads NGSIM's two layouts (classic whitespace ``.txt``, modern ``.csv``), ``highd`` highD's
three-file recordings (each driving direction its own recording), ``tracks`` the generic tracks csv.
"""

from ded.data.ranges import check_frame_rate
from ded.data.readers.highd import highd_tracks_in, looks_like_highd, read_highd
from ded.data.readers.ngsim import BENCHMARK_LOCATIONS, CLASSIC_COLUMNS, read_ngsim
from ded.data.readers.recording import Recording
from ded.data.readers.tracks import read_tracks_csv

__all__ = ["BENCHMARK_LOCATIONS", "CLASSIC_COLUMNS", "Recording", "check_frame_rate", "highd_tracks_in",
           "looks_like_highd", "read_highd", "read_ngsim", "read_tracks_csv"]
