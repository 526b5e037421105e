"""Demonstration data: the ``Demonstration`` record and its HDF5 format (``docs/demonstrations.md``)."""

from gtn_torch.data.demonstrations import (
    FORMAT_VERSION,
    Demonstration,
    check_demonstrations,
    group_by_skill,
    load_demonstrations,
    read_file_attrs,
    save_demonstrations,
)

__all__ = [
    "FORMAT_VERSION",
    "Demonstration",
    "check_demonstrations",
    "group_by_skill",
    "load_demonstrations",
    "read_file_attrs",
    "save_demonstrations",
]
