"""Reads back what a W&B offline run logged: its `.wandb` file (a LevelDB-style log of protobuf
records, which `wandb sync` uploads), without a network or a W&B server."""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

BLOCK = 32768
FILE_HEADER = 7  # ":W&B", magic, version
RECORD_HEADER = 7  # crc32, length, type
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def records(path: Path) -> list[bytes]:
    """The payloads of the log's records, reassembled across blocks."""
    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path}: not a W&B run file"
    out, pending, pos = [], b"", FILE_HEADER
    while pos + RECORD_HEADER <= len(data):
        left = BLOCK - pos % BLOCK
        if left < RECORD_HEADER:
            pos += left  # the block's tail is padding
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + RECORD_HEADER])
        payload = data[pos + RECORD_HEADER : pos + RECORD_HEADER + length]
        pos += RECORD_HEADER + length
        if kind == FULL:
            out.append(payload)
        elif kind == FIRST:
            pending = payload
        elif kind == MIDDLE:
            pending += payload
        elif kind == LAST:
            out.append(pending + payload)
        elif kind == 0 and length == 0:
            continue
    return out


def offline_run(directory: Path) -> dict[str, Any]:
    """The one offline run under `directory`: its run record's fields and config, its history
    rows (step -> {key: value}) and its summary."""
    from wandb.proto import wandb_internal_pb2 as pb

    (path,) = sorted(directory.rglob("offline-run-*/run-*.wandb"))
    run: dict[str, Any] = {"history": {}, "summary": {}, "config": {}}
    for payload in records(path):
        record = pb.Record()
        record.ParseFromString(payload)
        kind = record.WhichOneof("record_type")
        if kind == "run":
            r = record.run
            run |= {"name": r.display_name, "group": r.run_group, "job_type": r.job_type,
                    "project": r.project}  # fmt: skip
            run["config"] |= {i.key: json.loads(i.value_json) for i in r.config.update}
        elif kind == "config":
            run["config"] |= {i.key: json.loads(i.value_json) for i in record.config.update}
        elif kind == "history":
            items = {_key(i): json.loads(i.value_json) for i in record.history.item}
            run["history"][int(items.get("_step", record.history.step.num))] = items
        elif kind == "summary":
            run["summary"] |= {_key(i): json.loads(i.value_json) for i in record.summary.update}
    return run


def _key(item: Any) -> str:
    return item.key or "/".join(item.nested_key)
