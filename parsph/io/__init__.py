"""Output utilities for parsph: run summaries, snapshots, VTK series, gauges and plots.

Heavy dependencies (h5py, pyvista, matplotlib) are imported lazily inside the functions
that need them, so ``import parsph.io`` is cheap.
"""

from parsph.io.gauges import GaugeRecorder
from parsph.io.plots import plot_error_vs_runtime, plot_gauges, plot_map_2d, plot_profile_1d
from parsph.io.snapshots import FIELD_INFO, field_info, read_snapshot_h5, write_snapshot_h5
from parsph.io.summary import (
    SUMMARY_NAME,
    VALID_STATUS,
    make_summary,
    read_summary,
    to_jsonable,
    write_summary,
)
from parsph.io.vtk import VtkSeries

__all__ = [
    "FIELD_INFO",
    "SUMMARY_NAME",
    "VALID_STATUS",
    "GaugeRecorder",
    "VtkSeries",
    "field_info",
    "make_summary",
    "plot_error_vs_runtime",
    "plot_gauges",
    "plot_map_2d",
    "plot_profile_1d",
    "read_snapshot_h5",
    "read_summary",
    "to_jsonable",
    "write_snapshot_h5",
    "write_summary",
]
