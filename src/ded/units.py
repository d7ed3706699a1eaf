"""Units and sampling constants shared by the whole package (PROTOCOL sections 1 and 2)."""

FEET_TO_METRES = 0.3048  # NGSIM files are in feet; everything inside ded is in metres
FRAME_RATE_HZ = 10  # NGSIM frames
FRAME_DT_S = 1.0 / FRAME_RATE_HZ
DOWNSAMPLE = 2  # 10 Hz -> 5 Hz, by frame number
STEP_DT_S = DOWNSAMPLE * FRAME_DT_S  # 0.2 s between model points
HISTORY_POINTS = 16  # frames f-30, f-28, ..., f (3 s plus the current point)
FUTURE_POINTS = 25  # frames f+2, ..., f+50 (0.2 s .. 5.0 s)
HISTORY_FRAMES = (HISTORY_POINTS - 1) * DOWNSAMPLE  # 30
FUTURE_FRAMES = FUTURE_POINTS * DOWNSAMPLE  # 50
HORIZON_STEPS = (5, 10, 15, 20, 25)  # future indices (1-based) of 1, 2, 3, 4, 5 s
PARTITIONS = ("train", "val", "test")
HORIZON_S = FUTURE_POINTS * STEP_DT_S  # 5.0 s, the last future point
