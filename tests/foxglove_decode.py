"""Decoding Foxglove messages in tests, by the schema that travels with them (a protobuf
FileDescriptorSet, as the live protocol advertises and MCAP stores it), never by a
copy of the schema of our own."""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

_CLASSES: dict[tuple[str, bytes], Any] = {}


def decode(schema_name: str, schema: bytes, payload: bytes) -> Any:
    """A protobuf message of ``schema_name``, from its FileDescriptorSet ``schema``."""
    key = (schema_name, schema)
    if key not in _CLASSES:
        files = descriptor_pb2.FileDescriptorSet.FromString(schema)
        pool = descriptor_pool.DescriptorPool()
        for file in files.file:
            pool.Add(file)
        _CLASSES[key] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))
    return _CLASSES[key].FromString(payload)


def of(message: Any) -> Any:
    """A ``foxglove.messages`` object as the protobuf message it encodes to."""
    schema = type(message).get_schema()
    return decode(schema.name, schema.data, message.encode())


def grid_cells(grid: Any) -> dict[str, np.ndarray]:
    """A foxglove.Grid's fields as (rows, columns) arrays, row 0 at the grid's origin."""
    rows = len(grid.data) // grid.row_stride
    types = {1: np.uint8, 7: np.float32}  # PackedElementField.NumericType: UINT8, FLOAT32
    raw = np.frombuffer(grid.data, np.uint8).reshape(rows, grid.row_stride)
    cells = raw[:, : grid.column_count * grid.cell_stride].reshape(
        rows, grid.column_count, grid.cell_stride
    )
    out = {}
    for field in grid.fields:
        dtype = np.dtype(types[field.type])
        value = cells[:, :, field.offset : field.offset + dtype.itemsize].copy()
        out[field.name] = value.view(dtype)[..., 0]
    return out


def yaw(q: Any) -> float:
    """The heading of a rotation about z."""
    return float(2 * np.arctan2(q.z, q.w))


def read_mcap(data: bytes) -> dict[str, list[tuple[int, str, Any]]]:
    """Every message of an MCAP recording, decoded, by topic: (log time ns, schema
    name, message), in log-time order."""
    out: dict[str, list[tuple[int, str, Any]]] = {}
    reader = make_reader(io.BytesIO(data))
    for schema, channel, message in reader.iter_messages(log_time_order=True):
        if channel.message_encoding == "json":
            value = json.loads(message.data)
        else:
            assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
            value = decode(schema.name, schema.data, message.data)
        out.setdefault(channel.topic, []).append((message.log_time, schema.name, value))
    return out
