"""Readers and writers of recordings: CSV tables, ROS bags, PX4 ULog, the known datasets."""

from magfit.io.tables import (
    apply_to_csv,
    parse_columns,
    read_any,
    read_csv,
    read_table,
    recording_from_frame,
    write_csv,
)

__all__ = [
    "apply_to_csv",
    "parse_columns",
    "read_any",
    "read_csv",
    "read_table",
    "recording_from_frame",
    "write_csv",
]
