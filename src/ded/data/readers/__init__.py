"""The readers of trajectory files: each returns ``Recording``s (rows sorted by vehicle and frame, metres).

``ngsim`` reads NGSIM's two layouts (classic whitespace ``.txt``, modern ``.csv``).
"""

from ded.data.readers.ngsim import BENCHMARK_LOCATIONS, CLASSIC_COLUMNS, read_ngsim
from ded.data.readers.recording import Recording

__all__ = ["BENCHMARK_LOCATIONS", "CLASSIC_COLUMNS", "Recording", "read_ngsim"]
