"""Transitions appended to a run folder as they arrive, read back by a resumed learner and
by ``fbl_drake fit``."""

from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path

import numpy as np

from fbl_drake import checks

#: The file of records and the file of their layout, inside a transitions folder.
RECORDS_FILE, LAYOUT_FILE, BATCHES_FILE = "transitions.f64", "layout.json", "batches.jsonl"


def batch_key(theta: np.ndarray | None, *arrays: np.ndarray) -> str:
    """A digest of what a batch was asked to do (theta and the requests' arrays): a resumed
    learner asks for the same batch again and finds the rows it already has."""
    digest = hashlib.sha256()
    for array in (np.zeros(0) if theta is None else theta, *arrays):
        array = np.ascontiguousarray(array, dtype=float)
        digest.update(str(array.shape).encode())
        digest.update(array.tobytes())
    return digest.hexdigest()[:32]


class TransitionLog:
    """An append-only log of one-step transitions (x_k, v_k, u_hat_k, u_k, x_{k+1}, l_k) in a
    folder: ``transitions.f64`` holds fixed-size float64 records, ``layout.json`` their
    fields, ``batches.jsonl`` which batch (by :func:`batch_key`) each record belongs to.

    Every record is flushed to the operating system as it is appended, so a process killed
    at any moment loses at most the record it was writing (a torn last record is dropped
    when the log is read). Reading never executes anything from the files
    (``numpy.fromfile`` and JSON). Several robots' loops may append to one log, each in a
    thread of its own: a record and a batch's number are each written under a lock.

    Fields of a record: ``batch`` (its batch's number), ``row`` and ``step`` (where the
    transition stands in its batch), ``time`` (the robot's clock at x_k, s), ``valid``
    (1: a whole step of length dt), then ``x``, ``v``, ``u_hat``, ``u``, ``x_next`` and
    ``loss``.

    Args:
        folder: the log's folder (created if missing).
        num_states, num_inputs: n and m (the size of u and u_hat).
        meta: what the layout file records beside the fields (system, dt, source).
        num_outputs: q, the size of v (default: m).
    """

    def __init__(
        self,
        folder: str | os.PathLike,
        num_states: int,
        num_inputs: int,
        meta=None,
        num_outputs: int | None = None,
    ):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        n, m = int(num_states), int(num_inputs)
        q = m if num_outputs is None else int(num_outputs)
        self.fields = _fields(n, q, m)
        layout = {"fields": self.fields, "num_states": n, "num_inputs": m, "num_outputs": q}
        layout.update(meta or {})
        layout_path = self.folder / LAYOUT_FILE
        if layout_path.exists():
            old = json.loads(layout_path.read_text(encoding="utf-8"))
            if old["fields"] != self.fields:
                raise checks.ConfigError(
                    f"{layout_path} holds transitions of another layout "
                    f"(n, m, q) = ({old['num_states']}, {old['num_inputs']}, "
                    f"{old.get('num_outputs', old['num_inputs'])}), not ({n}, {m}, {q})"
                )
        else:
            layout_path.write_text(json.dumps(layout, indent=1), encoding="utf-8")
        self.width = sum(width for _, width in self.fields)
        self._batches = _read_batches(self.folder / BATCHES_FILE)
        self._records = open(self.folder / RECORDS_FILE, "ab")  # noqa: SIM115 (held open)
        self._lock = threading.Lock()
        self._truncate_torn_record()

    @classmethod
    def of(cls, folder: str | os.PathLike, problem) -> TransitionLog:
        """The log of a learning problem's transitions (its n, m, q; its system and dt
        recorded) in ``folder``."""
        return cls(
            folder,
            len(problem.state_box.low),
            problem.num_inputs,
            meta={"system": problem.factory.name, "dt": problem.reference.dt},
            num_outputs=problem.num_outputs,
        )

    def _truncate_torn_record(self) -> None:
        size = self._records.tell()
        whole = size - size % (8 * self.width)
        if whole != size:
            self._records.truncate(whole)
            self._records.seek(whole)

    def batch_number(self, key: str) -> int:
        """The number of the batch with ``key``: its old one, or the next (recorded)."""
        with self._lock:
            if key not in self._batches:
                self._batches[key] = len(self._batches)
                with open(self.folder / BATCHES_FILE, "a", encoding="utf-8") as f:
                    f.write(json.dumps({"key": key, "batch": self._batches[key]}) + "\n")
                    f.flush()
            return self._batches[key]

    def append(self, batch: int, row: int, step: int, time: float, valid: bool, **arrays) -> None:
        """Append one transition (``arrays``: x, v, u_hat, u, x_next, loss) and flush it."""
        values = {"batch": batch, "row": row, "step": step, "time": time, "valid": float(valid)}
        record = np.concatenate(
            [np.ravel(values[name] if name in values else arrays[name]) for name, _ in self.fields]
        ).astype(float)
        if record.size != self.width:
            raise ValueError(f"a transition record has {self.width} numbers, got {record.size}")
        with self._lock:
            self._records.write(record.tobytes())
            self._records.flush()

    def records_of(self, batch: int) -> dict[str, np.ndarray]:
        """Every record of batch number ``batch`` so far (fields as arrays)."""
        with self._lock:
            self._records.flush()
        records = read_transitions(self.folder)
        keep = records["batch"] == batch
        return {name: value[keep] for name, value in records.items()}

    def close(self) -> None:
        self._records.close()

    def __enter__(self) -> TransitionLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def _fields(n: int, q: int, m: int) -> list[list]:
    scalars = [["batch", 1], ["row", 1], ["step", 1], ["time", 1], ["valid", 1]]
    vectors = [["x", n], ["v", q], ["u_hat", m], ["u", m], ["x_next", n], ["loss", 1]]
    return scalars + vectors


def _read_batches(path: Path) -> dict[str, int]:
    batches = {}
    if path.exists():
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.strip():
                entry = json.loads(line)
                batches[entry["key"]] = int(entry["batch"])
    return batches


def read_transitions(folder: str | os.PathLike) -> dict[str, np.ndarray]:
    """The records of a transitions folder as arrays by field (a torn last record, from a
    process killed while writing it, is left out).

    Raises:
        FileNotFoundError: if ``folder`` holds no transition log.
        ConfigError: if its layout file is malformed.
    """
    folder = Path(folder)
    layout_path = folder / LAYOUT_FILE
    if not layout_path.exists():
        raise FileNotFoundError(f"{folder} holds no transition log ({LAYOUT_FILE} missing)")
    try:
        fields = [
            (str(name), int(width))
            for name, width in json.loads(layout_path.read_text(encoding="utf-8"))["fields"]
        ]
    except (ValueError, KeyError, TypeError) as error:
        raise checks.ConfigError(f"{layout_path} is not a transition layout: {error}") from error
    width = sum(w for _, w in fields)
    path = folder / RECORDS_FILE
    data = np.fromfile(path, dtype=np.float64) if path.exists() else np.zeros(0)
    data = data[: data.size - data.size % width].reshape(-1, width)
    out, start = {}, 0
    for name, w in fields:
        column = data[:, start : start + w]
        out[name] = column[:, 0] if w == 1 else column
        start += w
    for name in ("batch", "row", "step"):
        out[name] = out[name].astype(int)
    out["valid"] = out["valid"].astype(bool)
    return out
