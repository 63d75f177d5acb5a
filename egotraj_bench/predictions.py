"""Predictions files: score a model that cannot be imported here, as Trajnet++-style
benchmarks score submitted files.

Format (an npz, written with `write_predictions`, read with `read_predictions`):

| key | shape / type | meaning |
|---|---|---|
| `trajectories` | float `[N, K, 12, 2]` | K candidate futures per agent row, world metres, rows in the split file's order |
| `scores` (optional) | float `[N, K]` | higher = more likely; picks the top-K subset |
| `benchmark`, `split` | 0-d str | what the rows belong to |
| `data_sha256` | 0-d str (JSON) | the split's file checksums, as in a result record |

`egotraj-bench evaluate ... --save-predictions` writes one beside each record
(`<record stem>.predictions.npz`); `egotraj-bench score -b ID PREDS.npz --name NAME` turns one
into a normal record (same metrics, strata, leaderboard) without importing any model. A file
made for other data, with the wrong row count or shape, or with NaN, is refused.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from egotraj_bench.data.l2 import read_npz_arrays, sha256_of
from egotraj_bench.data.scenes import PRED_LEN, Observation
from egotraj_bench.errors import DataFormatError, EgoTrajError
from egotraj_bench.fileio import atomic_open
from egotraj_bench.metrics import rank_candidates
from egotraj_bench.predictor import Prediction, Predictor

READ_HINT = ("Give the npz file that `evaluate --save-predictions` or `egotraj_bench.predictions.write_predictions` wrote "
             "(keys: trajectories, scores, benchmark, split, data_sha256)")


class PredictionsFileError(EgoTrajError, ValueError):
    """A predictions file that cannot be scored against the data it names."""


@dataclass
class PredictionsFile:
    trajectories: np.ndarray
    scores: np.ndarray | None
    benchmark: str
    split: str
    data_sha256: dict[str, str]


def write_predictions(path: str | os.PathLike, trajectories: np.ndarray, scores: np.ndarray | None, *,
                      benchmark: str, split: str, data_sha256: dict[str, str]) -> Path:
    data = predictions_bytes(trajectories, scores, benchmark=benchmark, split=split, data_sha256=data_sha256)
    with atomic_open(path, "wb") as handle:
        handle.write(data)
    return Path(path)


def predictions_bytes(trajectories: np.ndarray, scores: np.ndarray | None, *, benchmark: str, split: str,
                      data_sha256: dict[str, str]) -> bytes:
    """The bytes of a predictions file (what `write_predictions` writes)."""
    import io

    arrays: dict[str, Any] = {
        "trajectories": np.asarray(trajectories, dtype=np.float32),
        "benchmark": np.asarray(benchmark), "split": np.asarray(split),
        "data_sha256": np.asarray(json.dumps(data_sha256, sort_keys=True)),
    }
    if scores is not None:
        arrays["scores"] = np.asarray(scores, dtype=np.float32)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    return buffer.getvalue()


def read_predictions(path: str | os.PathLike) -> PredictionsFile:
    """Read and check one predictions file (shapes, finiteness, identity keys)."""
    path = Path(path)
    if not path.is_file():
        raise PredictionsFileError(f"{path}: no such predictions file")
    try:  # the L2 reader's checks: headers and unpacked sizes first; a text, pickle or truncated file is named
        arrays = read_npz_arrays(path, hint=READ_HINT)
    except DataFormatError as exc:
        raise PredictionsFileError(str(exc).replace("not a readable npz file", "not a readable npz predictions "
                                                    "file", 1)) from exc
    missing = [k for k in ("trajectories", "benchmark", "split", "data_sha256") if k not in arrays]
    if missing:
        raise PredictionsFileError(f"{path}: missing key(s) {missing}; the file has {sorted(arrays)}")
    traj = arrays["trajectories"]
    if traj.ndim != 4 or traj.shape[2:] != (PRED_LEN, 2) or traj.dtype.kind != "f":
        raise PredictionsFileError(f"{path}: trajectories must be float [N, K, {PRED_LEN}, 2], found "
                                   f"{traj.dtype} {list(traj.shape)}")
    if not np.isfinite(traj).all():
        raise PredictionsFileError(f"{path}: trajectories hold {int((~np.isfinite(traj)).sum())} NaN/inf values")
    scores = arrays.get("scores")
    if scores is not None and (scores.shape != traj.shape[:2] or not np.isfinite(scores).all()):
        raise PredictionsFileError(f"{path}: scores must be finite [N, K] = {list(traj.shape[:2])}, found "
                                   f"{list(scores.shape)}")
    try:
        checksums = json.loads(str(arrays["data_sha256"]))
    except ValueError as exc:
        raise PredictionsFileError(f"{path}: data_sha256 is not JSON ({exc})") from exc
    return PredictionsFile(traj, scores, str(arrays["benchmark"]), str(arrays["split"]), checksums)


class FilePredictor(Predictor):
    """Serves the rows of a predictions file to `evaluate`, batch after batch in split order.

    Its config (the file's path and sha256) is part of the job identity, so another file is
    another job. Each batch's rows are checked against the split's row count as they go.
    """

    learned: ClassVar[bool] = False

    def __init__(self, *, path: str, sha256: str):
        super().__init__(path=str(path), sha256=str(sha256))
        self.file = read_predictions(path)
        if sha256_of(path) != sha256:
            raise PredictionsFileError(f"{path} changed since it was checked (sha256 differs); score it again")
        self.cursor = 0

    def seed(self, seed: int) -> None:
        super().seed(seed)
        self.cursor = 0  # `run_job` seeds once before the first batch

    def predict(self, obs: Observation, k: int) -> Prediction:
        rows = slice(self.cursor, self.cursor + obs.num_agents)
        if rows.stop > len(self.file.trajectories):
            raise PredictionsFileError(f"{self.config['path']}: has {len(self.file.trajectories)} rows, the split more")
        self.cursor = rows.stop
        trajectories = self.file.trajectories[rows].astype(np.float64)
        scores = None if self.file.scores is None else self.file.scores[rows].astype(np.float64)
        if k < trajectories.shape[1]:  # the K largest asked for fewer: its k best, ranked as the metrics do
            trajectories = rank_candidates(trajectories, scores, k)
            scores = None if scores is None else -np.sort(-scores, axis=1, kind="stable")[:, :k]
        return Prediction(trajectories, scores)


def check_against(file: PredictionsFile, path: str | os.PathLike, benchmark: str, split: str,
                  checksums: dict[str, str], num_agents: int) -> None:
    """Refuse a file made for other data, another split or another row count."""
    if (file.benchmark, file.split) != (benchmark, split):
        raise PredictionsFileError(f"{path} holds predictions for {file.benchmark}/{file.split}, "
                                   f"not {benchmark}/{split}")
    if file.data_sha256 != checksums:
        raise PredictionsFileError(f"{path} was made for other data ({file.data_sha256}); "
                                   f"{benchmark}/{split} here is {checksums}")
    if len(file.trajectories) != num_agents:
        raise PredictionsFileError(f"{path} has {len(file.trajectories)} rows; {benchmark}/{split} has {num_agents}")


def score(benchmark: str, path: str | os.PathLike, name: str, *, split: str | None = None,
          results_dir: str | os.PathLike | None = None, benchmark_options: dict[str, Any] | None = None,
          k_list: tuple[int, ...] = (1, 3, 5, 20), stratify: bool = False, force: bool = False,
          progress: bool = False, batch_size: int = 256):
    """Score a predictions file into a normal result record under the predictor name `name`.
    Every K must be at most the file's candidates per agent; with fewer K than candidates, the
    top-scored (or first) ones are scored. No model runs here, so there is nothing to isolate."""
    from egotraj_bench import benchmarks as bench_mod
    from egotraj_bench.custom import resolve_benchmark_ids
    from egotraj_bench.evaluate import evaluate
    from egotraj_bench.jobs import split_checksums
    from egotraj_bench.registry import predictor_registry

    path = Path(path).resolve()
    file = read_predictions(path)
    benchmark = resolve_benchmark_ids([benchmark])[0]
    split = split or file.split
    options = dict(benchmark_options or {})
    checksums = split_checksums(benchmark, options, split)
    scenes = bench_mod.get(benchmark, **options).load(split)
    check_against(file, path, benchmark, split, checksums, scenes.num_agents)
    most = file.trajectories.shape[1]
    ks = tuple(k for k in k_list if k <= most)
    if len(ks) < len(tuple(k_list)):
        above = [k for k in k_list if k > most]
        hint = f"score it with --k {' '.join(map(str, ks))}" if ks else f"score it with K values up to {most}"
        raise PredictionsFileError(f"{path} has {most} candidates per agent, fewer than K = "
                                   f"{', '.join(map(str, above))}; {hint}")
    if name in predictor_registry and predictor_registry.spec(name).target is not FilePredictor:
        raise PredictionsFileError(f"--name {name!r} is a registered predictor; choose another name for the file")
    added = name not in predictor_registry
    if added:  # for this call only: a file is not a model others should find by name
        predictor_registry.register(name, FilePredictor, summary=f"predictions file {path.name}")
    try:
        return evaluate(benchmark, [name], split=split, k_list=ks, results_dir=results_dir,
                        benchmark_options=options, predictor_config={name: {"path": str(path), "sha256": sha256_of(path)}},
                        stratify=stratify, force=force, progress=progress, batch_size=batch_size)
    finally:
        if added:
            predictor_registry.unregister(name)
