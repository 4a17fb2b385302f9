"""TensorBoard event files of a run folder, written while it trains, so `tensorboard --logdir runs/` shows a run
as it goes: per-step training scalars (the loss, every 10 steps) and per-round or per-evaluation metrics.

    log = events.EventLog(run_dir)            # RUN/tensorboard/events.out.tfevents.*
    log.scalars(step, {"train/loss": 0.03})
    log.close()

Written through tensorboardX (no TensorFlow or torch needed). metrics.csv / metrics.json stay the record a run
is judged by; the event files are for watching. A resumed run appends a new event file to the same folder, which
TensorBoard reads as one run.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Mapping

FOLDER = "tensorboard"  # inside the run folder, beside metrics.csv
# train-baseline's per-round scalars (tag round/NAME), from its metrics.csv row
ROUND_SCALARS = ("closed_loop_success", "action_accuracy", "on_policy_accuracy", "train_loss", "rollout_success",
                 "closed_loop_lifted", "episodes")
# meta-train's per-evaluation scalars (tag eval/NAME), from its metrics.csv row
EVAL_SCALARS = ("test_loss_maml_init", "test_loss_maml", "test_loss_base_init", "test_loss_base", "meta_loss")


class EventLog:
    """A tensorboardX SummaryWriter on `run_dir/tensorboard`; scalars that are None or not finite are skipped."""

    def __init__(self, run_dir: str | os.PathLike):
        from tensorboardX import SummaryWriter

        self.folder = pathlib.Path(run_dir) / FOLDER
        self._writer = SummaryWriter(logdir=str(self.folder), flush_secs=5)

    def scalars(self, step: int, values: Mapping[str, float | None]) -> None:
        for tag, v in values.items():
            if v is not None and not isinstance(v, bool) and math.isfinite(float(v)):
                self._writer.add_scalar(tag, float(v), int(step))

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()


def read_scalars(folder: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] from every event file under `folder` (what tests and notebooks check), read with
    tensorboardX's own protobufs."""
    from tensorboardX.proto import event_pb2

    out: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(pathlib.Path(folder).rglob("events.out.tfevents.*")):
        for record in _records(path):
            event = event_pb2.Event.FromString(record)
            for v in event.summary.value:
                out.setdefault(v.tag, []).append((int(event.step), float(v.simple_value)))
    return out


def _records(path: pathlib.Path):
    """The payloads of a TFRecord file (length, its CRC, data, its CRC; CRCs not checked)."""
    import struct

    with open(path, "rb") as f:
        while header := f.read(12):
            if len(header) < 12:
                return
            (n,) = struct.unpack("<Q", header[:8])
            data = f.read(n)
            f.read(4)
            if len(data) < n:
                return
            yield data
