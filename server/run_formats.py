"""A stored run's samples as CSV and as JSON, made a batch of rows at a time from an
iterable (the store's reader yields them in batches), so that a run of a million
control steps is never whole in memory. Pure: rows in, bytes out.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

from server.run_reader import READ_BATCH, SAMPLE_COLUMNS


def csv_chunks(samples: Iterable[Mapping[str, Any]], batch: int = READ_BATCH) -> Iterator[bytes]:
    """The header, then the samples' rows, in the store's columns (UTF-8)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(SAMPLE_COLUMNS))
    writer.writeheader()
    for n, sample in enumerate(samples, 1):
        writer.writerow(sample)
        if n % batch == 0:
            yield _drain(out)
    yield _drain(out)


def json_chunks(
    row: Mapping[str, Any], samples: Iterable[Mapping[str, Any]], batch: int = READ_BATCH
) -> Iterator[bytes]:
    """``{...row, "samples": [...]}``, as Starlette's JSONResponse writes the same dict
    (compact, UTF-8, no NaN): a client sees the same bytes as before it was streamed."""
    head = _dumps({**row, "samples": []})
    assert head.endswith("[]}")
    parts = [head[:-2]]
    for n, sample in enumerate(samples):
        parts.append(("," if n else "") + _dumps(sample))
        if (n + 1) % batch == 0:
            yield "".join(parts).encode()
            parts = []
    parts.append("]}")
    yield "".join(parts).encode()


def _dumps(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def _drain(out: io.StringIO) -> bytes:
    text = out.getvalue()
    out.seek(0)
    out.truncate()
    return text.encode()
