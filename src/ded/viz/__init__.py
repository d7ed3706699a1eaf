"""Figures (`ded plot`): scenes, the endpoint calibration, training curves, RMSE against horizon, replays.

Every figure is drawn with matplotlib's object API on its own ``Figure`` (no global pyplot state), in
metres, and written by ``save_figure`` (PNG or PDF by the suffix, renamed into place when complete).
"""
