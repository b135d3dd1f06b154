"""The one place that touches the disk: bounded reads (:mod:`posecli.io.read`) and writes that
never destroy what they do not own (:mod:`posecli.io.write`)."""

from posecli.io.read import BoundedReader, input_error, read_bytes, read_text
from posecli.io.write import (
    atomic_write,
    check_output,
    keep_files,
    keep_replaced,
    remove_abandoned_parts,
    remove_outputs,
    write_files,
    write_stdout,
)

__all__ = [
    "BoundedReader", "atomic_write", "check_output", "input_error", "keep_files", "keep_replaced",
    "read_bytes", "read_text",
    "remove_abandoned_parts", "remove_outputs", "write_files", "write_stdout",
]
