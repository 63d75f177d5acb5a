"""Fetch the public data files into the data root, verified by sha256.

Three sources, each in its own folder under `settings.data_root()`:

- `eth_ucy`: the Social-GAN ETH-UCY text files (82), copied byte for byte from the GitHub
  repository DSL-Lab/MoFlow at a pinned commit; their sums ship with the package
  (`eth_ucy_SHA256SUMS`), so a changed upstream file is caught.
- `egotraj`, `t2fpv`: the L2 npz files of the EgoTraj-Bench release on the Hugging Face hub;
  the expected sum is the hub's LFS sha256 unless `PINNED_SHA256` names one.

Every file is written to a temporary name in its destination folder, checked, then renamed,
so a final name only ever holds a verified file. A failure raises `DownloadError` saying
how to get the files by hand; files finished before it are kept.
"""

from __future__ import annotations

import difflib
import hashlib
import http.client
import os
import shutil
import tempfile
import urllib.error
import urllib.request
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any

from tqdm import tqdm

from egotraj_bench import settings
from egotraj_bench.data.eth_ucy import FOLDS, data_root
from egotraj_bench.data.l2 import sha256_of
from egotraj_bench.data.scenes import SPLITS
from egotraj_bench.errors import DownloadError, UnknownIdError
from egotraj_bench.fileio import atomic_open, atomic_write_bytes
from egotraj_bench.registry import parse_id

SOURCES: dict[str, str] = {
    "eth_ucy": "ETH-UCY pedestrian trajectories, Social-GAN text files (82 files, GitHub DSL-Lab/MoFlow)",
    "egotraj": "EgoTraj-TBD L2 npz files, train/val/test (Hugging Face ZoeyLIU1999/EgoTraj-Bench)",
    "t2fpv": "T2FPV-ETH L2 npz files, 5 folds x train/val/test (Hugging Face ZoeyLIU1999/EgoTraj-Bench)",
}

DEFAULT_TIMEOUT = 30.0
SUMS_NAME = "SHA256SUMS"

ETH_UCY_URL_ENV = "EGOTRAJ_BENCH_ETH_UCY_URL"
ETH_UCY_COMMIT = "b524a2231f047cd365c02871f2930e31b3c279b3"
ETH_UCY_URL = f"https://raw.githubusercontent.com/DSL-Lab/MoFlow/{ETH_UCY_COMMIT}/"
ETH_UCY_BROWSE = f"https://github.com/DSL-Lab/MoFlow/tree/{ETH_UCY_COMMIT}/data/eth_ucy/original"

HUB_REPO = "ZoeyLIU1999/EgoTraj-Bench"
HUB_FOLDERS = {"egotraj": "L2-processed/EgoTraj-TBD", "t2fpv": "L2-processed/T2FPV-ETH"}
HUB_FILES: dict[str, list[str]] = {
    "egotraj": [f"egotraj_tbd_{split}.npz" for split in SPLITS],
    "t2fpv": [f"t2fpv_{fold}_{split}.npz" for fold in FOLDS for split in SPLITS],
}
# Expected sha256 by npz file name; an entry here wins over the hub's LFS metadata.
PINNED_SHA256: dict[str, str] = {}

_CHUNK = 1 << 20


# ---------------------------------------------------------------------------- checks


def verify_folder(folder: Path, sums: Mapping[str, str]) -> list[str]:
    """Relative paths in `sums` that are missing under `folder` or have another sha256."""
    folder = Path(folder)
    bad = []
    for rel, expected in sums.items():
        path = folder / rel
        if not path.is_file() or sha256_of(path) != expected.lower():
            bad.append(rel)
    return bad


def eth_ucy_sums() -> dict[str, str]:
    """The 82 expected sums shipped with the package, as {relative path: sha256}."""
    return _parse_sums(_eth_ucy_sums_text())


def _eth_ucy_sums_text() -> str:
    return resources.files("egotraj_bench.data").joinpath("eth_ucy_SHA256SUMS").read_text("ascii")


def _parse_sums(text: str) -> dict[str, str]:
    """Read `sha256sum` output: '<hex>  <path>' per line ('*' marks binary mode)."""
    sums = {}
    for line in text.splitlines():
        if not line.strip():
            continue
        digest, _, rel = line.partition(" ")
        sums[rel.strip().lstrip("*")] = digest.lower()
    return sums


# ---------------------------------------------------------------------------- ETH-UCY


def eth_ucy_remote_path(rel: str) -> str:
    """Where a local `raw/...` or `splits/...` file lives in the MoFlow repository."""
    parts = rel.split("/")
    if parts[0] == "raw" and len(parts) == 2:
        return f"data/eth_ucy/original/raw/all_data/{parts[1]}"
    if parts[0] == "splits" and len(parts) == 4:
        return "data/eth_ucy/original/" + "/".join(parts[1:])
    raise ValueError(f"{rel!r} is not an ETH-UCY data path (raw/<scene>.txt or splits/<fold>/<split>/<file>)")


def download_eth_ucy(
    dest: Path | None = None,
    *,
    base_url: str | None = None,
    force: bool = False,
    progress: bool = True,
    timeout: float = DEFAULT_TIMEOUT,
) -> Path:
    """Fetch the ETH-UCY files that are missing or wrong, verify all 82, write SHA256SUMS.

    `base_url` (else env `EGOTRAJ_BENCH_ETH_UCY_URL`, else the pinned MoFlow commit) is the
    root that the repository paths (`data/eth_ucy/original/...`) are appended to.
    """
    folder = data_root(dest)
    base = base_url or os.environ.get(ETH_UCY_URL_ENV) or ETH_UCY_URL
    if not base.endswith("/"):
        base += "/"
    manual = ETH_UCY_BROWSE if base == ETH_UCY_URL else base + "data/eth_ucy/original/"
    hint = (
        f"download the files by hand from {manual} (raw/all_data/<scene>.txt -> raw/<scene>.txt, "
        f"<fold>/<split>/<file> -> splits/<fold>/<split>/<file>) and put them in {folder}, "
        f"or set {settings.DATA_ENV} to a folder that has them"
    )
    sums = eth_ucy_sums()
    todo = list(sums) if force else verify_folder(folder, sums)
    for rel in tqdm(todo, desc="ETH-UCY", unit="file", disable=not progress or not todo):
        url = base + eth_ucy_remote_path(rel)
        _fetch_url(url, folder / rel, sums[rel], timeout=timeout, hint=hint)
    sums_file = folder / SUMS_NAME
    text = _eth_ucy_sums_text()
    if not sums_file.is_file() or sums_file.read_text("ascii") != text:
        atomic_write_bytes(sums_file, text.encode("ascii"))
    return folder


def _fetch_url(url: str, final: Path, expected: str, *, timeout: float, hint: str) -> None:
    """Stream `url` into a temp file next to `final`, check sha256, rename; else DownloadError."""
    digest = hashlib.sha256()
    with atomic_open(final, "wb") as out:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as response:
                for block in iter(lambda: response.read(_CHUNK), b""):
                    digest.update(block)
                    out.write(block)
        except urllib.error.HTTPError as exc:
            raise DownloadError(f"could not download {url}: HTTP {exc.code} {exc.reason}; {hint}") from exc
        except urllib.error.URLError as exc:
            raise DownloadError(f"could not download {url}: {exc.reason}; {hint}") from exc
        except TimeoutError as exc:
            raise DownloadError(f"could not download {url}: no answer within {timeout:g} s; {hint}") from exc
        except (OSError, http.client.HTTPException, ValueError) as exc:
            raise DownloadError(f"could not download {url}: {exc!r}; {hint}") from exc
        actual = digest.hexdigest()
        if actual != expected:
            raise DownloadError(
                f"checksum mismatch for {url}: expected sha256 {expected}, got {actual}; {hint}"
            )


# ---------------------------------------------------------------------------- Hugging Face hub


def download_hub(
    source: str,
    files: list[str] | None = None,
    dest: Path | None = None,
    *,
    revision: str = "main",
    force: bool = False,
    progress: bool = True,
) -> Path:
    """Fetch L2 npz files of `egotraj` or `t2fpv` from the hub, each checked against its sha256.

    `files` are npz names (default: all of the source). Present files with the right sum are
    kept; if the hub cannot be reached but every requested file is present, they are kept too.
    """
    if source not in HUB_FILES:
        raise UnknownIdError(f"{source!r} is not a hub source; use one of {sorted(HUB_FILES)}")
    names = list(HUB_FILES[source]) if files is None else list(files)
    unknown = [name for name in names if name not in HUB_FILES[source]]
    if unknown:
        raise UnknownIdError(f"{source} has no file(s) {unknown}; it has {HUB_FILES[source]}")
    folder = Path(dest) if dest is not None else settings.source_dir(source)
    paths = {name: f"{HUB_FOLDERS[source]}/{name}" for name in names}

    def hint(name: str | None = None) -> str:
        site = f"https://huggingface.co/datasets/{HUB_REPO}"
        if name is None:
            where = f"the files by hand from {site}/tree/{revision}/{HUB_FOLDERS[source]} and put them"
        else:
            where = f"{name} by hand from {site}/resolve/{revision}/{paths[name]} and put it"
        return (
            f"download {where} in {folder}, "
            f"or set {settings.DATA_ENV} to a folder that has them"
        )

    pinned = {name: PINNED_SHA256[name].lower() for name in names if name in PINNED_SHA256}
    unpinned = [name for name in names if name not in pinned]
    try:
        expected = {**_hub_sha256([paths[name] for name in unpinned], revision), **pinned}
    except DownloadError as exc:
        if not force and all((folder / name).is_file() for name in names):
            return folder  # offline, but everything asked for is already here
        raise DownloadError(f"{exc}; {hint()}") from exc
    for name in names:
        if name not in expected:
            raise DownloadError(
                f"hub file {HUB_REPO}/{paths[name]} (revision {revision}) is missing or has no "
                f"LFS sha256 to check it against; {hint(name)}"
            )
    todo = [
        name for name in names
        if force or not (folder / name).is_file() or sha256_of(folder / name) != expected[name]
    ]
    folder.mkdir(parents=True, exist_ok=True)
    with _hub_progress_bars(progress):
        for name in tqdm(todo, desc=source, unit="file", disable=not progress or not todo):
            _fetch_hub(paths[name], revision, folder / name, expected[name], hint=hint(name))
    return folder


def _hub_errors() -> tuple[type[BaseException], ...]:
    """What the installed huggingface_hub raises when offline, refused or timed out.

    OSError covers its own offline and not-found errors (and requests' errors in old
    versions); the HTTP library's base error (httpx style) covers connection errors and
    timeouts, found through the bases of HfHubHTTPError so no HTTP library is named here.
    """
    from huggingface_hub.utils import EntryNotFoundError, HfHubHTTPError

    http_bases = tuple(base for base in HfHubHTTPError.__mro__ if base.__name__ == "HTTPError")
    return (OSError, EntryNotFoundError, *http_bases)


def _hub_sha256(repo_paths: list[str], revision: str) -> dict[str, str]:
    """{npz name: LFS sha256} from the hub's metadata for the given repository paths."""
    if not repo_paths:
        return {}
    import huggingface_hub

    try:
        entries = huggingface_hub.HfApi().get_paths_info(
            HUB_REPO, repo_paths, repo_type="dataset", revision=revision
        )
    except _hub_errors() as exc:
        raise DownloadError(
            f"could not read the file list of hub dataset {HUB_REPO} (revision {revision}): {exc!r}"
        ) from exc
    sums = {}
    for entry in entries:
        lfs = getattr(entry, "lfs", None)
        sha256 = getattr(lfs, "sha256", None) if lfs is not None else None
        if sha256:
            sums[Path(entry.path).name] = str(sha256).lower()
    return sums


def _fetch_hub(repo_path: str, revision: str, final: Path, expected: str, *, hint: str) -> None:
    """Download one hub file into a temp folder next to `final`, check sha256, rename."""
    import huggingface_hub

    where = f"hub file {HUB_REPO}/{repo_path} (revision {revision})"
    tmp_dir = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.", suffix=".part"))
    try:
        try:
            got = Path(
                huggingface_hub.hf_hub_download(
                    HUB_REPO, repo_path, repo_type="dataset", revision=revision, local_dir=tmp_dir
                )
            )
        except _hub_errors() as exc:
            raise DownloadError(f"could not download {where}: {exc!r}; {hint}") from exc
        if got.is_symlink():  # old versions may link into the hub cache: take a real copy
            copy = tmp_dir / f"{final.name}.copy"
            shutil.copyfile(got, copy)
            got = copy
        actual = sha256_of(got)
        if actual != expected:
            raise DownloadError(
                f"checksum mismatch for {where}: expected sha256 {expected}, got {actual}; {hint}"
            )
        os.replace(got, final)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


@contextmanager
def _hub_progress_bars(enabled: bool) -> Iterator[None]:
    """Silence the hub's per-byte bars while `progress=False`, then restore their state."""
    from huggingface_hub import utils

    if enabled or utils.are_progress_bars_disabled():
        yield
        return
    utils.disable_progress_bars()
    try:
        yield
    finally:
        utils.enable_progress_bars()


# ---------------------------------------------------------------------------- by name


def downloadable_ids() -> list[str]:
    """Every name `download` accepts, spelled out (fold placeholders expanded)."""
    folds = ["ETH" if fold == "eth" else fold.capitalize() for fold in FOLDS]  # as registered
    return [
        *SOURCES,
        "EgoTraj-TBD-v0",
        "T2FPV-ETH-v0",
        *(f"T2FPV-ETH-{fold}-v0" for fold in folds),
        "ETH-UCY-v0",
        *(f"ETH-UCY-{fold}-v0" for fold in folds),
        "EgoSim-ETH-...-v0",
    ]


def download(source_or_benchmark: str, **kwargs: Any) -> Path:
    """Fetch what a source name or a benchmark id needs; keyword arguments go to the fetcher.

    Sources: `eth_ucy`, `egotraj`, `t2fpv`. Benchmark ids: `EgoTraj-TBD-v0`, `T2FPV-ETH-v0`,
    `T2FPV-ETH-<Fold>-v0` (that fold only), `ETH-UCY-v0`, `ETH-UCY-<Fold>-v0` and
    `EgoSim-ETH-...` (all ETH-UCY, which the simulated benchmarks are built from).
    """
    key = source_or_benchmark
    if key == "eth_ucy":
        return download_eth_ucy(**kwargs)
    if key in HUB_FILES:
        return download_hub(key, **kwargs)
    name, version = parse_id(key)
    if version is not None:
        if name == "EgoTraj-TBD":
            return download_hub("egotraj", **kwargs)
        if name == "T2FPV-ETH":
            return download_hub("t2fpv", **kwargs)
        fold = _fold_of(name, "T2FPV-ETH-")
        if fold is not None:
            return download_hub("t2fpv", [f"t2fpv_{fold}_{split}.npz" for split in SPLITS], **kwargs)
        if name == "ETH-UCY" or _fold_of(name, "ETH-UCY-") is not None:
            return download_eth_ucy(**kwargs)
        if name == "EgoSim-ETH" or name.startswith("EgoSim-ETH-"):
            return download_eth_ucy(**kwargs)
    known = downloadable_ids()
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.6)
    suggestion = f" Did you mean {', '.join(close)}?" if close else ""
    raise UnknownIdError(f"nothing to download for {key!r}.{suggestion} Downloadable: {', '.join(known)}")


def _fold_of(name: str, prefix: str) -> str | None:
    """The lower-cased fold in `<prefix><Fold>`, or None when `name` is not of that form."""
    if not name.startswith(prefix):
        return None
    fold = name[len(prefix) :].lower()
    return fold if fold in FOLDS else None
