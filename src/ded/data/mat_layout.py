"""CS-LSTM's ``TrainSet.mat`` / ``ValSet.mat`` / ``TestSet.mat`` layout, shared by reader and writer (DESIGN, "The package").

The layout is the one ``preprocess_data.m`` of CS-LSTM (Deo & Trivedi 2018, nachiket92/conv-social-pooling)
saves with ``save('TrainSet', 'traj', 'tracks')``: MATLAB's default ``-v7``, which is the MAT 5 on-disk
format with compressed variables. ``scipy.io.savemat(format="5", do_compression=True)`` writes that same
format, and ``scipy.io.loadmat`` (what CS-LSTM's Python loader uses) reads it; MATLAB ``-v7.3`` files are
HDF5 and are not read by ``mat_reader``.

``traj``: (N, 47) single, one row per kept sample, in feet and 10 Hz frames:

- 1 dataset id (1-based), 2 vehicle id, 3 frame, 4 local x (lateral, NGSIM ``Local_X``), 5 local y
  (longitudinal, ``Local_Y``), 6 lane (US-101 lanes 6 and above, i.e. auxiliary lane and ramps, merged into 6);
- 7 lateral manoeuvre: 1 keep, 2 left, 3 right. With the vehicle's rows numbered 1..n and ``ub = min(n, i + 40)``,
  ``lb = max(1, i - 40)``: 3 if ``lane(ub) > lane(i)`` or ``lane(i) > lane(lb)``, else 2 if either inequality
  holds the other way, else 1 (NGSIM lanes count from the left, so a larger lane id is to the right);
- 8 longitudinal manoeuvre: 1 normal, 2 braking. With ``ub = min(n, i + 50)``, ``lb = max(1, i - 30)``:
  1 if ``ub == i`` or ``lb == i``, else 2 when ``vFut / vHist < 0.8`` for the mean speeds per row
  ``vHist = (y(i) - y(lb)) / (i - lb)``, ``vFut = (y(ub) - y(i)) / (ub - i)``;
- 9..47 the 13 x 3 grid: neighbour vehicle ids (0 empty) of the same dataset and frame, any partition,
  with ``dy`` their local y minus the sample's and ``|dy| < 90`` ft: left lane (``lane - 1``) cells 1..13,
  own lane cells 14..26 (``dy != 0``, which leaves out the vehicle itself), right lane (``lane + 1``) cells
  27..39, cell = base + round((dy + 90) / 15) with base 1, 14, 27 and MATLAB's round (half away from
  zero). When two vehicles fall in one cell, the later row of the raw file wins; rows are in
  (vehicle, frame) order, so that is the larger vehicle id.

All of this arithmetic is single precision in ``preprocess_data.m``; it is done in float32 in ``mat_writer``
too, so that the labels and cells are the ones the MATLAB script gives for the same positions.

``tracks``: cell array indexed ``{dataset id, vehicle id}`` holding each vehicle of the file's partition as a
3 x T single array ``[frame; x; y]`` (feet), all its rows; empty cells are ``[]``. Its size is (largest
dataset id, largest vehicle id) of the partition, as MATLAB grows it.

A sample is kept when the 31st frame of its track is at most its frame and the track's last frame is
above ``frame + 1`` (the script's ``tracks{..}(1,31) <= t && tracks{..}(1,end) > t+1``: 30 earlier rows
and, with contiguous frames, at least two later ones).

``mat_reader`` reads these files into recordings (``ded prepare``); ``mat_writer`` writes a cache into them
(``ded export-mat``).
"""

from __future__ import annotations

import numpy as np

FILE_NAMES = ("TrainSet.mat", "ValSet.mat", "TestSet.mat")  # partition codes 0 train, 1 val, 2 test
TRAJ_COLUMNS = 47
GRID_ROWS = 13  # cells along the road per lane
GRID_CELLS = 3 * GRID_ROWS
GRID_HALF_LENGTH_FT = np.float32(90.0)
CELL_LENGTH_FT = np.float32(15.0)
GRID_BASE = {-1: 1, 0: 14, 1: 27}  # lane offset (left, own, right) -> first (1-based) cell
LATERAL_WINDOW = 40  # rows (4 s) before and after, lateral manoeuvre
HISTORY_WINDOW, FUTURE_WINDOW = 30, 50  # rows (3 s, 5 s), longitudinal manoeuvre
BRAKING_RATIO = 0.8
EARLIER_ROWS = 30  # a kept sample has its track's 31st frame at or before it
US101_MERGED_LANE = 6
