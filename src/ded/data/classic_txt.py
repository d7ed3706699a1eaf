"""Writing NGSIM's classic layout: 18 space-separated columns, no header, feet (as NGSIM ships it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ded.data.readers import CLASSIC_COLUMNS

NGSIM_COLUMNS = CLASSIC_COLUMNS  # the 18 columns written, in order
DECIMALS = {"Local_X": 3, "Local_Y": 3, "Global_X": 3, "Global_Y": 3, "v_Length": 1, "v_Width": 1,
            "v_Vel": 2, "v_Acc": 2, "Space_Headway": 2, "Time_Headway": 2}


def write_classic_txt(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write the 18 NGSIM columns as space-separated text without a header (pyarrow's C++ writer)."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv

    arrays = []
    for name in NGSIM_COLUMNS:
        values = columns[name]
        if name in DECIMALS:
            values = np.round(values.astype(np.float64), DECIMALS[name]) + 0.0  # + 0.0: no "-0"
        else:
            values = values.astype(np.int64)
        arrays.append(pa.array(values))
    table = pa.Table.from_arrays(arrays, names=NGSIM_COLUMNS)
    options = pa_csv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    pa_csv.write_csv(table, str(path), write_options=options)
