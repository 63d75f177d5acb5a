"""Mutation testing of the core with mutmut 3, one source file at a time against its own tests.

Not part of CI (minutes per file on 2 cores). Run from the repository root:

    python experiments/mutation.py                 # every file below
    python experiments/mutation.py metrics l2      # some of them
    python experiments/mutation.py --survivors metrics   # also print the surviving mutants

Why a per-file staging tree: the repo installs `predictors/` as `egotraj_bench.predictors`
(setuptools package-dir), while mutmut names a mutant's module after its file path and puts
its copy first on sys.path. Mutating `predictors/cofe.py` in place would give mutants named
`predictors.cofe` that the tests (importing `egotraj_bench.predictors.cofe`) never reach, or
worse, the tests would import the unmutated editable install. So each file gets a stage
`.mutation/<name>/` laid out as installed (`egotraj_bench/predictors/...`), mutmut runs
there, and the stage's `mutants/egotraj_bench` is what the tests import: the harness checks
that before trusting a score (a run where no mutant is reached by any test is an error).

    python experiments/mutation.py --named         # the named bugs of issue 18 (a few minutes)
    python experiments/mutation.py --again cofe    # after adding tests: recheck only what they reach

`--again` reruns only the mutants the last run of a file did not kill, in a fresh stage with
the repository's current tests, and keeps the other verdicts (added tests cannot un-kill a
mutant); the source file must be unchanged since that run (else `--again` says to run
afresh). The merged verdicts are written to the stage's `verdicts.json`.

Prints `file  killed/total  score` per file; exit status 1 when a file scores below 80%
(with --named: when a named mutant survives).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ROOT / ".mutation"
GOAL = 0.80

# This test rewrites a predictor's source file and expects a new code fingerprint; in mutmut's
# trampolined copy the fingerprint does not see the edit, so its clean run fails: left out.
EDITS_CODE = "--deselect=tests/test_evaluate.py::test_editing_a_predictors_code_is_a_new_job"
# name: (file in the repo, path inside the staged package, focused test files)
TARGETS: dict[str, tuple[str, str, list[str]]] = {
    "metrics": ("egotraj_bench/metrics.py", "egotraj_bench/metrics.py",
                ["tests/test_metrics.py", "tests/test_core_pins.py::test_metrics_pins"]),
    "l2": ("egotraj_bench/data/l2.py", "egotraj_bench/data/l2.py", ["tests/data/test_l2.py"]),
    "evaluate": ("egotraj_bench/evaluate.py", "egotraj_bench/evaluate.py",
                 ["tests/test_core_pins.py", "tests/test_evaluate.py", "tests/test_records.py", "tests/test_custom.py",
                  "tests/test_executors.py::test_parallel_workers_train_without_their_own_bars", EDITS_CODE]),
    "records": ("egotraj_bench/records.py", "egotraj_bench/records.py",
                ["tests/test_records.py", "tests/test_core_pins.py"]),
    "jobs": ("egotraj_bench/jobs.py", "egotraj_bench/jobs.py",
             ["tests/test_jobs.py", "tests/test_core_pins.py", "tests/test_evaluate.py", EDITS_CODE]),
    "cofe": ("predictors/cofe.py", "egotraj_bench/predictors/cofe.py",
             ["tests/predictors/test_cofe.py", "tests/predictors/test_cofe_pins.py"]),
    "transform": ("predictors/transform.py", "egotraj_bench/predictors/transform.py",
                  ["tests/predictors/test_transform.py",
                   "tests/predictors/test_flow.py::test_rotation_puts_reference_vector_on_plus_x_and_to_world_inverts",
                   "tests/predictors/test_flow.py::test_stats_and_normalisation_round_trip",
                   "tests/predictors/test_flow.py::test_batches_pad_with_masks",
                   "tests/predictors/test_flow.py::test_capped_training_slots_keep_a_random_subset_in_order",
                   "tests/predictors/test_flow.py::test_inference_batches_group_similar_sizes_within_a_row_budget"]),
}
# The bugs issue 18 names, as hand-written mutants: (file in the repo, text, replacement,
# tests that must fail). `--named` applies each to a staged copy and runs its tests; every
# one must be killed. mutmut's generated mutants cover the rest.
NAMED: list[tuple[str, str, str, str, list[str]]] = [
    ("record reused whatever its job key", "egotraj_bench/evaluate.py",
     'if record["job_key"] != job.key:', "if False:", ["tests/test_core_pins.py"]),
    ("train/val checksums dropped for learned predictors", "egotraj_bench/jobs.py",
     'splits = [job.split] + (["train", "val"] if predictor.learned else [])', "splits = [job.split]",
     ["tests/test_core_pins.py"]),
    ("fit on val, select on train", "egotraj_bench/evaluate.py",
     "predictor.fit(train, val,", "predictor.fit(val, train,", ["tests/test_core_pins.py"]),
    ("checkpoints selected on the training split", "predictors/training.py",
     "predictor.validate(val_set,", "predictor.validate(_validation_subset(train, config),",
     ["tests/predictors/test_training.py::test_the_best_epoch_is_chosen_on_val_alone"]),
    ("predictor never seeded", "egotraj_bench/evaluate.py",
     "    predictor.seed(job.seed)\n    accumulator", "    accumulator", ["tests/test_core_pins.py"]),
    ("job key ignores the K list", "egotraj_bench/jobs.py",
     '"k_list": list(job.k_list),', '"k_list": None,', ["tests/test_core_pins.py"]),
    ("reconstructed history dropped", "egotraj_bench/evaluate.py",
     "predicted_history=prediction.history,", "predicted_history=None,", ["tests/test_core_pins.py"]),
    ("CoFE supervised with the noisy history", "predictors/cofe.py",
     "self.supervision(self(batch.history), batch.past)", "self.supervision(self(batch.history), batch.history)",
     ["tests/predictors/test_cofe_pins.py"]),
    ("CoFE e2e supervised with the noisy history", "predictors/cofe.py",
     "cofe_loss = CoFENet.supervision(u_hat, batch.past)", "cofe_loss = CoFENet.supervision(u_hat, batch.history)",
     ["tests/predictors/test_cofe_pins.py"]),
    ("base predicts from the raw history", "predictors/cofe.py",
     "self.base.predict(dataclasses.replace(obs, history=history), k)", "self.base.predict(obs, k)",
     ["tests/predictors/test_cofe_pins.py"]),
    ("pre base trained on uncorrected scenes", "predictors/cofe.py",
     'if self.setting("mode") == "pre":', "if False:", ["tests/predictors/test_cofe_pins.py"]),
    ("detach_correction ignored", "predictors/cofe.py", "if self.detach:", "if False:",
     ["tests/predictors/test_cofe_pins.py"]),
    ("miss rate from the top-1 candidate", "egotraj_bench/metrics.py",
     "(fde.min(axis=1) > MISS_THRESHOLD)", "(fde[:, 0] > MISS_THRESHOLD)", ["tests/test_core_pins.py::test_metrics_pins"]),
    ("collisions on the lowest-ranked path", "egotraj_bench/metrics.py",
     "collisions(ranked[:, 0], seq_start_end)", "collisions(ranked[:, -1], seq_start_end)",
     ["tests/test_core_pins.py::test_metrics_pins"]),
    ("nonego/ metrics include ego rows", "egotraj_bench/metrics.py",
     '_mean(per_row[~ego])', "_mean(per_row)", ["tests/test_core_pins.py::test_metrics_pins"]),
    ("official JADE batch of 256 scenes", "egotraj_bench/metrics.py",
     "OFFICIAL_BATCH = 512", "OFFICIAL_BATCH = 256", ["tests/test_core_pins.py::test_metrics_pins"]),
    ("L2: scenes with zero agents accepted", "egotraj_bench/data/l2.py",
     "if (num_peds < 1).any():", "if False:", ["tests/data/test_l2.py"]),
    ("L2: strata of the wrong length accepted", "egotraj_bench/data/l2.py",
     "_expect(path, key, np.asarray(arrays[key]), (n,), None)", "pass", ["tests/data/test_l2.py"]),
    ("L2: gaps between scenes accepted", "egotraj_bench/data/l2.py",
     "if sse[0, 0] != 0 or (sse[1:, 0] != sse[:-1, 1]).any() or", "if sse[0, 0] != 0 or",
     ["tests/data/test_l2.py"]),
    ("L2: is_ego of any dtype accepted", "egotraj_bench/data/l2.py",
     '_expect(path, "is_ego", is_ego, (n,), "bool")', '_expect(path, "is_ego", is_ego, (n,), None)',
     ["tests/data/test_l2.py"]),
    ("BiFlow history left in the rotated frame", "predictors/flow_common.py",
     "history = transform.to_world(history, np.zeros_like(feats.origin), feats.rot)", "pass",
     ["tests/predictors/test_flow.py::test_a_perfect_history_reconstruction_comes_back_as_the_observed_world_history"]),
    ("VRNN rolls out from the first history step", "predictors/vrnn.py",
     "self.rollout(h, batch.history[:, -1], eps_future", "self.rollout(h, batch.history[:, 0], eps_future",
     ["tests/predictors/test_baselines.py::test_vrnn_samples_differ_across_k_and_start_at_the_last_position"]),
]


def installed_path(repo_file: str) -> str:
    """Where a repo file lives in the staged (installed) layout."""
    for folder in ("predictors", "leaderboard"):
        if repo_file.startswith(folder + "/"):
            return "egotraj_bench/" + repo_file
    return repo_file


def run_named(words: list[str]) -> int:
    """Apply each named mutant (those whose description holds one of `words`, or all) to a
    staged copy and run its tests; all must fail."""
    where = stage("metrics")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(where), "PYTHONDONTWRITEBYTECODE": "1"}
    survived = []
    chosen = [m for m in NAMED if not words or any(w in m[0] for w in words)]
    for what, repo_file, old, new, tests in chosen:
        target = where / installed_path(repo_file)
        original = target.read_text()
        if original.count(old) != 1:
            raise SystemExit(f"named mutant {what!r}: {old!r} is not once in {repo_file}; update NAMED")
        target.write_text(original.replace(old, new))
        try:
            proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                                   "-m", "not slow", *tests], cwd=where, env=env, capture_output=True, text=True)
        finally:
            target.write_text(original)
        verdict = "killed" if proc.returncode == 1 else "SURVIVED" if proc.returncode == 0 else f"error {proc.returncode}"
        print(f"{verdict:9s} {what}  ({repo_file})", flush=True)
        if verdict != "killed":
            survived.append(what)
    print(f"named mutants: {len(chosen) - len(survived)}/{len(chosen)} killed")
    return 1 if survived else 0


# mutmut's exit-code classes (mutmut.stats.status_by_exit_code) that count in the score;
# "no tests" (no test reaches the mutated function) counts as not killed.
COUNTED = ("killed", "survived", "no tests", "timeout", "suspicious", "segfault")
NOT_KILLED = ("survived", "no tests")
# Equivalent mutants: no input can tell them apart from the original. (file key, text of the
# removed line, text of the added line, why); matched against `mutmut show` of each
# survivor, so they follow the code when mutant numbers shift. They leave the score.
EQUIVALENT: list[tuple[str, str, str, str]] = [
    ("metrics", "strict=True)]", "edges[1:], )]", "zip over edges[:-1] and edges[1:]: equal lengths by construction"),
    ("metrics", "strict=True)]", "strict=False)]", "zip over edges[:-1] and edges[1:]: equal lengths by construction"),
    ("metrics", "strict=True)]", "strict=None)]", "zip over edges[:-1] and edges[1:]: equal lengths by construction"),
    ("metrics", "0, len(edges) - 1)", "0, None)", "searchsorted - 1 is at most len(edges) - 1 already"),
    ("metrics", "0, len(edges) - 1)", "0, len(edges) + 1)", "searchsorted - 1 is at most len(edges) - 1 already"),
    ("metrics", "dtype=object)[index]", "dtype=None)[index]", "a str array indexes and casts to the same strings"),
    ("metrics", "dtype=object)[index]", "np.asarray(names, )[index]", "a str array indexes and casts to the same strings"),
    ("metrics", 'float("nan")', 'float("NAN")', "float() parses NaN case-insensitively"),
    ("metrics", 'kind in "iu"', 'kind in "XXiuXX"', "dtype kinds are one letter: 'i'/'u' are in both strings"),
    ("metrics", "counts[counts > 1]", "counts[counts >= 1]", "a one-agent scene has only its own (inf) gap"),
    ("metrics", "= np.inf", "= None", "None stores NaN, and NaN < radius is False like inf"),
    ("metrics", 'errstate(invalid="ignore", divide="ignore")', "errstate(", "for finite histories the division "
     "is by max(count, 1): no invalid or divide warning to silence"),
    ("metrics", "axis=1, kind=", "), kind=", "argsort's default axis is the last, axis 1 of [N, K] scores"),
    ("metrics", 'kind="stable"', 'kind="STABLE"', "numpy reads the sort kind case-insensitively"),
    ("metrics", "seq_start_end[:, 0], axis=0)", "seq_start_end[:, 0], )", "reduceat's default axis is 0"),
    ("metrics", "else per_row[:0]", "else per_row[:1]", "no scene means no row: both slices are empty"),
    ("metrics", "if len(counts) else", "if (len(counts)) or True else", "reduceat of no rows at no index is empty"),
    ("metrics", "counts.reshape((-1,)", "counts.reshape((-2,)", "numpy takes any negative size as 'the rest'"),
    ("metrics", ".astype(float))", ".astype(None))", "astype(None) is float64"),
    ("records", 'record.get("schema", 1), "job_key"', "", "upgrade_v1 is only given schema-1 records (or ones "
     "without a schema): every default and key spelling reads 1"),
    ("records", 'if key != "schema"}', "", "the upgrade sets `schema` again right after"),
    ("records", 'setdefault("code_sha256", None)', 'setdefault("code_sha256", )', "setdefault's default is None"),
    ("records", "allow_nan=False)", "allow_nan=", "jsonable has already turned every NaN/inf into null"),
    ("records", 'encoding="utf-8"', 'encoding=', "the machines run a UTF-8 locale; UTF-8 is spelled either way"),
    ("jobs", "allow_nan=False)", "allow_nan=None)", "json.dumps tests allow_nan for truth: None refuses NaN like False"),
    ("jobs", "index, count = -1, 0", "index, count = +1, 0", "any sentinel outside 0 <= index < count is refused"),
    ("jobs", "index, count = -1, 0", "index, count = -2, 0", "any sentinel outside 0 <= index < count is refused"),
    ("jobs", "index, count = -1, 0", "index, count = -1, 1", "any sentinel outside 0 <= index < count is refused"),
    ("jobs", '("builtins", "abc", "typing")', '("XXbuiltinsXX", "abc", "typing")',
     "the builtins module has no __file__: _module_closure skips it either way"),
    ("l2", "handle.read(1 << 20)", "handle.read(None)", "the block size changes the reads, not the digest"),
    ("l2", "handle.read(1 << 20)", "handle.read(2 << 20)", "the block size changes the reads, not the digest"),
    ("l2", "handle.read(1 << 20)", "handle.read(1 << 21)", "the block size changes the reads, not the digest"),
    ("l2", "arr.shape, strict=True)", "arr.shape, strict=None)", "ndim is compared first: the lengths are equal"),
    ("l2", "arr.shape, strict=True)", "arr.shape, strict=False)", "ndim is compared first: the lengths are equal"),
    ("l2", "arr.shape, strict=True)", "arr.shape, )", "ndim is compared first: the lengths are equal"),
    ("l2", '"float": "f"', '"float": "XXfXX"', "dtype kinds are one letter, never X: the same kinds pass"),
    ("l2", '"int": "iu"', '"int": "XXiuXX"', "dtype kinds are one letter, never X: the same kinds pass"),
    ("l2", '"bool": "biu"', '"bool": "XXbiuXX"', "dtype kinds are one letter, never X: the same kinds pass"),
    ("l2", "elif len(found) > 1:", "elif len(found) >= 1:", "one candidate is taken by the branch before"),
    ("l2", 'ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED)', 'ZipFile(handle, "w", )',
     "every member sets its own compress_type"),
    ("l2", "date_time=(1980, 1, 1, 0, 0, 0))", 'ZipInfo(f"{key}.npy", )', "ZipInfo's default date_time is 1980-01-01 00:00:00"),
    ("l2", "date_time=(1980, 1, 1, 0, 0, 0))", "date_time=(1980, 1, 1, 0, 0, 1))",
     "zip stores seconds in 2 s steps: 1 s is stored as 0"),
    ("l2", "allow_pickle=False)", "allow_pickle=None)", "write_array tests allow_pickle for truth: None refuses like False"),
    ("l2", 'atomic_open(path, "wb")', "atomic_open(path, )", "atomic_open's default mode is wb"),
    ("l2", "astype(np.float32, copy=False)", "astype(np.float32, copy=None)", "copy= only decides whether a float32 "
     "array is copied; the values and dtype are the same"),
    ("l2", "astype(np.float32, copy=False)", "astype(np.float32, copy=True)", "copy= only decides whether a float32 "
     "array is copied; the values and dtype are the same"),
    ("l2", "astype(np.float32, copy=False)", "astype(np.float32, )", "copy= only decides whether a float32 "
     "array is copied; the values and dtype are the same"),
    ("l2", "read_array(member, allow_pickle=False)", "read_array(member, ", "object dtypes are refused from the "
     "header before read_array: it never meets a pickle"),
    ("l2", 'is_ego.dtype.kind != "b"', 'is_ego.dtype.kind != "XXbXX"', "a bool array's values are all 0/1: "
     "the isin test passes it anyway"),
    ("l2", 'is_ego.dtype.kind != "b"', 'is_ego.dtype.kind != "B"', "a bool array's values are all 0/1: "
     "the isin test passes it anyway"),
    ("l2", 'head.decode("utf-8", errors="ignore")', 'head.decode(errors="ignore")', "decode's default codec is utf-8"),
    ("l2", 'head.decode("utf-8", errors="ignore")', 'head.decode("UTF-8", errors="ignore")', "codec names are "
     "case-insensitive"),
    ("transform", "zip(starts, counts, strict=True)", "zip(starts, counts, ", "starts and counts come from one array"),
    ("transform", "-1, dtype=np.int64)", "-1, dtype=None)", "np.full of the int -1 is int64 already"),
    ("transform", "-1, dtype=np.int64)", "width), -1, )", "np.full of the int -1 is int64 already"),
    ("transform", "replace=False)", "replace=None)", "Generator.choice tests `replace` for truth: None is False"),
    ("transform", ".reshape(points.shape[0], -1, 2)", ".reshape(points.shape[0], -2, 2)",
     "numpy takes any negative size as 'the rest'"),
    ("transform", 'einsum("nij,ntj->nti"', 'einsum("NIJ,NTJ->NTI"', "einsum subscripts are names: the same contraction"),
    ("transform", "np.stack([c, s], -1), np.stack([-s, c], -1)], -2)", "+1)", "c and s are 1-d: axis 1 is axis -1"),
    ("transform", "np.asarray(future, dtype=np.float64) - origin", "np.asarray(future, ",
     "origin is float64, so the difference is float64 either way"),
    ("transform", ".reshape(local.shape[0], -1, 2)", ".reshape(local.shape[0], -2, 2)",
     "numpy takes any negative size as 'the rest'"),
]


def stage(name: str) -> Path:
    """A copy of the repo laid out as installed, configured to mutate one file."""
    _, inside, tests = TARGETS[name]
    where = STAGES / name
    shutil.rmtree(where, ignore_errors=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.png", "*.pyc")
    shutil.copytree(ROOT / "egotraj_bench", where / "egotraj_bench", ignore=ignore)
    shutil.copytree(ROOT / "predictors", where / "egotraj_bench" / "predictors", ignore=ignore)
    shutil.copytree(ROOT / "leaderboard", where / "egotraj_bench" / "leaderboard", ignore=ignore)
    shutil.copytree(ROOT / "tests", where / "tests", ignore=ignore)
    for extra in ("docs", "README.md", "examples"):
        source = ROOT / extra
        if source.is_dir():
            shutil.copytree(source, where / extra, ignore=ignore)
        elif source.exists():
            shutil.copy2(source, where / extra)
    config = {
        "source_paths": ["egotraj_bench"],
        "only_mutate": [inside],
        "pytest_add_cli_args_test_selection": [t for t in tests if not t.startswith("-")],
        "pytest_add_cli_args": ["-p", "no:cacheprovider", "-m", "not slow", *(t for t in tests if t.startswith("-"))],
        "also_copy": ["docs", "README.md", "examples"],
        "use_git_change_detection": False,
    }
    lines = ["[tool.pytest.ini_options]", 'testpaths = ["tests"]',
             'markers = ["slow: long benchmarks"]', "", "[tool.mutmut]"]
    lines += [f"{key} = {json.dumps(value)}" for key, value in config.items()]
    (where / "pyproject.toml").write_text("\n".join(lines) + "\n")
    return where


def statuses(where: Path) -> dict[str, str]:
    """Mutant name -> status, from `mutmut results --all true`."""
    out = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=where,
                         capture_output=True, text=True, check=True).stdout
    found = {}
    for line in out.splitlines():
        key, sep, status = line.strip().rpartition(": ")
        if sep and "__mutmut_" in key:
            found[key] = status
    return found


def previous_verdicts(name: str) -> dict[str, str]:
    """The verdicts of a finished stage, for `--again` (its source file must be unchanged)."""
    repo_file, inside, _ = TARGETS[name]
    where = STAGES / name
    if not (where / "mutants").is_dir():
        raise SystemExit(f"{name}: no finished stage at {where}; run without --again first")
    if (where / inside).read_bytes() != (ROOT / repo_file).read_bytes():
        raise SystemExit(f"{name}: {repo_file} changed since its stage was made; run without --again")
    merged = where / "verdicts.json"  # an earlier --again run: its merged verdicts
    found = json.loads(merged.read_text()) if merged.exists() else statuses(where)
    (STAGES / f"{name}.previous.json").write_text(json.dumps(found, indent=1, sort_keys=True))  # kept if this fails
    return found


def run(name: str, children: int, survivors: bool, again: bool = False) -> float:
    """Mutate one file and score it. `again`: rerun only the mutants the last run did not
    kill, in a fresh stage with the current tests, and keep the other verdicts (added tests
    cannot un-kill a mutant; changed ones could, so after weakening a test run afresh)."""
    before = previous_verdicts(name) if again else {}
    recheck = sorted(k for k, v in before.items() if v in NOT_KILLED)
    where = stage(name)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.run([sys.executable, "-m", "mutmut", "run", "--max-children", str(children), *recheck],
                          cwd=where, env=env, capture_output=True, text=True)
    (where / "run.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0:
        raise SystemExit(f"{name}: mutmut failed (see {where / 'run.log'}):\n{(proc.stdout + proc.stderr)[-3000:]}")
    found = statuses(where)
    if again:
        found = {**before, **{k: found.get(k, before[k]) for k in recheck}}
        (where / "verdicts.json").write_text(json.dumps(found, indent=1, sort_keys=True))
    if not found or all(s == "no tests" for s in found.values()):
        raise SystemExit(f"{name}: no mutant was reached by a test: the tests do not import the mutated copy")
    equivalent = {key: why for key, status in found.items() if status in NOT_KILLED
                  for why in [equivalent_reason(name, where, key)] if why}
    counted = {k: s for k, s in found.items() if s in COUNTED and k not in equivalent}
    killed = sum(s not in NOT_KILLED for s in counted.values())
    score = killed / len(counted) if counted else float("nan")
    others = {s: sum(v == s for v in found.values()) for s in set(found.values()) - set(COUNTED)}
    if equivalent:
        others["equivalent"] = len(equivalent)
    print(f"{TARGETS[name][0]:32s} {killed:4d}/{len(counted):<4d} {100 * score:5.1f}%"
          + (f"  (not counted: {others})" if others else ""), flush=True)
    if survivors:
        for key, status in sorted(counted.items()):
            if status in NOT_KILLED:
                print(f"    {status}: {key}")
                print("".join(f"        {line}\n" for line in diff_lines(where, key)), end="")
    return score


def diff_lines(where: Path, mutant: str) -> list[str]:
    """The changed lines of one mutant (`mutmut show`), '-' then '+'."""
    out = subprocess.run([sys.executable, "-m", "mutmut", "show", mutant], cwd=where, capture_output=True,
                         text=True).stdout
    return [line for line in out.splitlines() if line[:2] in ("- ", "+ ")]


def equivalent_reason(name: str, where: Path, mutant: str) -> str | None:
    """Why a surviving mutant is equivalent (an EQUIVALENT entry matches its diff), or None."""
    entries = [e for e in EQUIVALENT if e[0] == name]
    if not entries:
        return None
    lines = diff_lines(where, mutant)
    removed = [line for line in lines if line.startswith("- ")]
    added = [line for line in lines if line.startswith("+ ")]
    for _, old, new, why in entries:
        if any(old in line for line in removed) and any(new in line for line in added):
            return why
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help=f"files to mutate, of {', '.join(TARGETS)} (default: all)")
    parser.add_argument("--max-children", type=int, default=2)
    parser.add_argument("--survivors", action="store_true", help="list surviving mutants")
    parser.add_argument("--named", action="store_true", help="only the hand-written mutants of issue 18")
    parser.add_argument("--again", action="store_true",
                        help="recheck a finished stage with the current tests (only the mutants they reach)")
    args = parser.parse_args()
    if args.named:
        return run_named(args.names)  # names: words of the descriptions to pick
    unknown = sorted(set(args.names) - set(TARGETS))
    if unknown and not args.named:
        parser.error(f"unknown file(s) {unknown}; choose from {list(TARGETS)}")
    scores = {name: run(name, args.max_children, args.survivors, args.again) for name in args.names or TARGETS}
    low = [name for name, score in scores.items() if not score >= GOAL]
    if low:
        print(f"below {GOAL:.0%}: {', '.join(low)}")
    return 1 if low else 0


if __name__ == "__main__":
    raise SystemExit(main())
