"""Units and sampling constants shared by the whole package (PROTOCOL sections 1 and 2).

The protocol's grid is 5 Hz: 16 history points over 3 s and 25 future points over 5 s. Every
recording keeps its own frame rate (10 Hz NGSIM, 25 Hz highD, any multiple of 5 Hz a user gives):
``frames_per_step(rate)`` frames lie between two protocol points. The 10 Hz constants below are
NGSIM's, used where the rate is NGSIM's by definition (the simulator, the streaming predictor).
"""

FEET_TO_METRES = 0.3048  # NGSIM files are in feet; everything inside ded is in metres
LANE_WIDTH_M = 12 * FEET_TO_METRES  # NGSIM's nominal 12 ft lane (simulated roads, writers); derived lanes use ded.data.lanes
FRAME_RATE_HZ = 10  # NGSIM frames
FRAME_DT_S = 1.0 / FRAME_RATE_HZ
PROTOCOL_RATE_HZ = 5  # the model points' rate
DOWNSAMPLE = FRAME_RATE_HZ // PROTOCOL_RATE_HZ  # 10 Hz -> 5 Hz, by frame number
STEP_DT_S = 1.0 / PROTOCOL_RATE_HZ  # 0.2 s between model points
HISTORY_POINTS = 16  # frames f-30, f-28, ..., f at 10 Hz (3 s plus the current point)
FUTURE_POINTS = 25  # frames f+2, ..., f+50 at 10 Hz (0.2 s .. 5.0 s)
HISTORY_FRAMES = (HISTORY_POINTS - 1) * DOWNSAMPLE  # 30 (10 Hz frames)
FUTURE_FRAMES = FUTURE_POINTS * DOWNSAMPLE  # 50 (10 Hz frames)
HORIZON_STEPS = (5, 10, 15, 20, 25)  # future indices (1-based) of 1, 2, 3, 4, 5 s
PARTITIONS = ("train", "val", "test")
HORIZON_S = FUTURE_POINTS * STEP_DT_S  # 5.0 s, the last future point
STRIDE_UNIT_S = 0.1  # an anchor stride S means anchors every S x 0.1 s (NGSIM's frames), at any rate


def frames_per_step(frame_rate_hz: int) -> int:
    """Frames of a ``frame_rate_hz`` recording between two protocol points (2 at 10 Hz, 5 at 25 Hz)."""
    if frame_rate_hz < PROTOCOL_RATE_HZ or frame_rate_hz % PROTOCOL_RATE_HZ:
        raise ValueError(f"a frame rate of {frame_rate_hz} Hz is not a multiple of the protocol's {PROTOCOL_RATE_HZ} Hz")
    return frame_rate_hz // PROTOCOL_RATE_HZ


def stored_frame_step(frame_rate_hz: int) -> int:
    """Every how many frames a recording is kept in the cache: all of them up to 10 Hz, else every
    frame of the finest grid of at most 10 Hz that divides the rate (10 Hz where it does, 5 Hz else:
    25 Hz highD is kept at 5 Hz, every 5th frame), so that a cache holds no row the protocol never reads
    beyond NGSIM's 0.1 s anchors."""
    frames_per_step(frame_rate_hz)  # checks the rate
    if frame_rate_hz <= FRAME_RATE_HZ:
        return 1
    return frame_rate_hz // FRAME_RATE_HZ if frame_rate_hz % FRAME_RATE_HZ == 0 else frame_rate_hz // PROTOCOL_RATE_HZ
