"""Downloads: ETH-UCY over real HTTP from a local server, hub files through faked hub calls."""

from __future__ import annotations

import functools
import hashlib
import http.server
import os
import shutil
import socket
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub
import pytest
from huggingface_hub.errors import HfHubHTTPError, LocalEntryNotFoundError, OfflineModeIsEnabled

from egotraj_bench.data import download as dl
from egotraj_bench.errors import DownloadError, UnknownIdError

SHARED_ENV = "EGOTRAJ_BENCH_SHARED"


def _shared_eth_ucy() -> Path | None:
    """The shared ETH-UCY copy: env EGOTRAJ_BENCH_SHARED, else EGOTRAJ_BENCH_DATA (the data root
    the other tests use), else the fallback data folder beside the repo root."""
    roots = [Path(os.environ[name]) for name in (SHARED_ENV, "EGOTRAJ_BENCH_DATA") if os.environ.get(name)]
    roots.append(Path(__file__).resolve().parents[2] / ".." / "shared" / "data")
    for root in roots:
        for candidate in (root / "eth_ucy", root / "data" / "eth_ucy"):
            if (candidate / "SHA256SUMS").is_file():
                return candidate.resolve()
    return None


def _leftovers(folder: Path) -> list[Path]:
    """Temp files or folders (dot names) that a download may have left behind."""
    return [path for path in folder.rglob(".*")]


# ---------------------------------------------------------------------------- ETH-UCY over HTTP


@pytest.fixture
def shared() -> Path:
    folder = _shared_eth_ucy()
    if folder is None:
        pytest.skip(f"shared ETH-UCY data not found (set {SHARED_ENV} to the shared data folder)")
    return folder


@pytest.fixture
def mirror(shared: Path, tmp_path: Path) -> Path:
    """A folder laid out like the MoFlow repository paths, built from the shared copy."""
    root = tmp_path / "mirror"
    for rel in dl.eth_ucy_sums():
        target = root / dl.eth_ucy_remote_path(rel)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shared / rel, target)
    return root


class _Server:
    """A real HTTP server on 127.0.0.1 serving one folder, counting GET requests."""

    def __init__(self, root: Path):
        self.requests: list[str] = []
        requests = self.requests

        class Handler(http.server.SimpleHTTPRequestHandler):
            def do_GET(self) -> None:
                requests.append(self.path)
                super().do_GET()

            def log_message(self, format: str, *args: object) -> None:
                pass

        handler = functools.partial(Handler, directory=str(root))
        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/"
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self.thread.start()

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture
def server(mirror: Path):
    running = _Server(mirror)
    yield running
    running.stop()


def test_eth_ucy_downloads_all_files_and_skips_good_ones(server, shared: Path, tmp_path: Path):
    dest = tmp_path / "eth_ucy"
    sums = dl.eth_ucy_sums()
    assert len(sums) == 82

    assert dl.download_eth_ucy(dest, base_url=server.url, progress=False) == dest
    assert dl.verify_folder(dest, sums) == []
    for rel in sums:
        assert (dest / rel).read_bytes() == (shared / rel).read_bytes(), rel
    assert (dest / "SHA256SUMS").read_bytes() == (shared / "SHA256SUMS").read_bytes()
    assert len(server.requests) == 82
    assert _leftovers(dest) == []

    dl.download_eth_ucy(dest, base_url=server.url, progress=False)
    assert len(server.requests) == 82  # nothing fetched again

    (dest / "raw/biwi_hotel.txt").write_bytes(b"not the data\n")
    (dest / "splits/zara2/val/uni_examples_val.txt").unlink()
    dl.download_eth_ucy(dest, base_url=server.url, progress=False)
    assert sorted(server.requests[82:]) == [
        "/data/eth_ucy/original/raw/all_data/biwi_hotel.txt",
        "/data/eth_ucy/original/zara2/val/uni_examples_val.txt",
    ]
    assert dl.verify_folder(dest, sums) == []

    dl.download_eth_ucy(dest, base_url=server.url, force=True, progress=False)
    assert len(server.requests) == 84 + 82


def test_eth_ucy_url_and_data_root_from_environment(server, tmp_path: Path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path / "data"))
    monkeypatch.setenv(dl.ETH_UCY_URL_ENV, server.url.rstrip("/"))
    folder = dl.download("ETH-UCY-Hotel-v0", progress=False)
    assert folder == tmp_path / "data" / "eth_ucy"
    assert dl.verify_folder(folder, dl.eth_ucy_sums()) == []


def test_eth_ucy_corrupted_file_on_server(server, mirror: Path, tmp_path: Path):
    bad_rel = "raw/students001.txt"  # sixth in order: the five before it must survive
    remote = mirror / dl.eth_ucy_remote_path(bad_rel)
    data = bytearray(remote.read_bytes())
    data[100] = ord("7") if data[100] != ord("7") else ord("8")
    remote.write_bytes(bytes(data))
    dest = tmp_path / "eth_ucy"

    with pytest.raises(DownloadError) as info:
        dl.download_eth_ucy(dest, base_url=server.url, progress=False)
    message = str(info.value)
    assert "checksum mismatch" in message
    assert dl.eth_ucy_remote_path(bad_rel) in message
    assert "by hand" in message and "EGOTRAJ_BENCH_DATA" in message
    assert not (dest / bad_rel).exists()
    assert _leftovers(dest) == []
    assert not (dest / "SHA256SUMS").exists()
    sums = dl.eth_ucy_sums()
    done = list(sums)[: list(sums).index(bad_rel)]
    assert len(done) == 5
    assert dl.verify_folder(dest, {rel: sums[rel] for rel in done}) == []


def test_eth_ucy_missing_file_on_server_is_http_error(server, tmp_path: Path):
    with pytest.raises(DownloadError, match="HTTP 404"):
        dl.download_eth_ucy(tmp_path / "eth_ucy", base_url=server.url + "elsewhere/", progress=False)
    assert _leftovers(tmp_path / "eth_ucy") == []


def test_eth_ucy_stopped_server(mirror: Path, tmp_path: Path):
    stopped = _Server(mirror)
    stopped.stop()
    dest = tmp_path / "eth_ucy"
    with pytest.raises(DownloadError) as info:
        dl.download_eth_ucy(dest, base_url=stopped.url, progress=False, timeout=5)
    message = str(info.value)
    assert stopped.url + "data/eth_ucy/original/raw/all_data/biwi_eth.txt" in message
    assert "by hand" in message and str(dest) in message and "EGOTRAJ_BENCH_DATA" in message
    assert [path for path in dest.rglob("*") if path.is_file()] == []


def test_eth_ucy_silent_server_times_out(tmp_path: Path):
    with socket.socket() as listener:  # accepts connections (backlog) but never answers
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        url = f"http://127.0.0.1:{listener.getsockname()[1]}/"
        with pytest.raises(DownloadError, match="could not download"):
            dl.download_eth_ucy(tmp_path / "eth_ucy", base_url=url, progress=False, timeout=0.3)
    assert _leftovers(tmp_path / "eth_ucy") == []


def test_verify_folder_reports_missing_and_wrong(tmp_path: Path):
    (tmp_path / "a.txt").write_bytes(b"a")
    (tmp_path / "b.txt").write_bytes(b"b")
    sums = {
        "a.txt": hashlib.sha256(b"a").hexdigest(),
        "b.txt": hashlib.sha256(b"not b").hexdigest(),
        "sub/c.txt": hashlib.sha256(b"c").hexdigest(),
    }
    assert dl.verify_folder(tmp_path, sums) == ["b.txt", "sub/c.txt"]


# ---------------------------------------------------------------------------- hub (faked)


class _FakeHub:
    """Stands in for HfApi.get_paths_info and hf_hub_download; records what was asked."""

    def __init__(self, monkeypatch):
        self.content: dict[str, bytes] = {}
        self.sums: dict[str, str] = {}
        self.info_calls: list[dict] = []
        self.fetched: list[str] = []
        self.info_error: Exception | None = None
        self.fetch_error: Exception | None = None
        monkeypatch.setattr(huggingface_hub.HfApi, "get_paths_info", self._get_paths_info)
        monkeypatch.setattr(huggingface_hub, "hf_hub_download", self._hf_hub_download)

    def add(self, source: str, name: str) -> bytes:
        data = f"npz bytes of {name}\n".encode()
        path = f"{dl.HUB_FOLDERS[source]}/{name}"
        self.content[path] = data
        self.sums[path] = hashlib.sha256(data).hexdigest()
        return data

    def _get_paths_info(self, repo_id, paths, *, repo_type=None, revision=None, **kwargs):
        # Set on the HfApi class as a bound method of this fake, so no HfApi `self` arrives.
        self.info_calls.append(
            {"repo_id": repo_id, "paths": list(paths), "repo_type": repo_type, "revision": revision}
        )
        if self.info_error is not None:
            raise self.info_error
        return [
            SimpleNamespace(path=path, lfs=SimpleNamespace(sha256=self.sums[path]))
            for path in paths
            if path in self.sums
        ]

    def _hf_hub_download(self, repo_id, filename, *, repo_type=None, revision=None, local_dir=None, **kwargs):
        assert repo_id == dl.HUB_REPO and repo_type == "dataset"
        self.fetched.append(filename)
        target = Path(local_dir) / filename
        target.parent.mkdir(parents=True, exist_ok=True)
        if self.fetch_error is not None:
            target.write_bytes(b"half a fi")  # what an interrupted transfer leaves
            raise self.fetch_error
        target.write_bytes(self.content[filename])
        return str(target)


@pytest.fixture
def hub(monkeypatch) -> _FakeHub:
    fake = _FakeHub(monkeypatch)
    for source, names in dl.HUB_FILES.items():
        for name in names:
            fake.add(source, name)
    return fake


def _http_connect_error() -> Exception:
    """A connection failure as the HTTP library under the installed huggingface_hub raises it."""
    base = next(cls for cls in HfHubHTTPError.__mro__ if cls.__name__ == "HTTPError")
    library = sys.modules[base.__module__.split(".")[0]]
    error_class = getattr(library, "ConnectError", None) or library.ConnectionError
    return error_class("[Errno -2] Name or service not known")


def test_hub_download_success_then_skip(hub: _FakeHub, tmp_path: Path):
    folder = dl.download_hub("egotraj", dest=tmp_path, progress=False)
    assert folder == tmp_path
    names = dl.HUB_FILES["egotraj"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
    for name in names:
        assert (tmp_path / name).read_bytes() == hub.content[f"L2-processed/EgoTraj-TBD/{name}"]
    assert hub.info_calls[0]["repo_id"] == "ZoeyLIU1999/EgoTraj-Bench"
    assert hub.info_calls[0]["repo_type"] == "dataset"
    assert hub.info_calls[0]["revision"] == "main"
    assert len(hub.fetched) == 3

    dl.download_hub("egotraj", dest=tmp_path, progress=False)
    assert len(hub.fetched) == 3  # all present and verified

    dl.download_hub("egotraj", dest=tmp_path, revision="v1.0", force=True, progress=False)
    assert len(hub.fetched) == 6
    assert hub.info_calls[-1]["revision"] == "v1.0"


def test_hub_checksum_mismatch_leaves_no_file(hub: _FakeHub, tmp_path: Path):
    hub.sums["L2-processed/EgoTraj-TBD/egotraj_tbd_val.npz"] = "0" * 64
    with pytest.raises(DownloadError) as info:
        dl.download_hub("egotraj", dest=tmp_path, progress=False)
    message = str(info.value)
    assert "checksum mismatch" in message and "egotraj_tbd_val.npz" in message
    assert "by hand" in message and "EGOTRAJ_BENCH_DATA" in message
    assert not (tmp_path / "egotraj_tbd_val.npz").exists()
    assert (tmp_path / "egotraj_tbd_train.npz").is_file()  # finished before the failure: kept
    assert _leftovers(tmp_path) == []


def test_hub_pinned_sum_wins(hub: _FakeHub, tmp_path: Path, monkeypatch):
    name = "egotraj_tbd_test.npz"
    path = f"L2-processed/EgoTraj-TBD/{name}"
    right = hub.sums[path]
    hub.sums[path] = "f" * 64  # the hub would be wrong; the pin is right
    monkeypatch.setitem(dl.PINNED_SHA256, name, right)
    dl.download_hub("egotraj", [name], dest=tmp_path, progress=False)
    assert (tmp_path / name).read_bytes() == hub.content[path]
    assert all(path not in call["paths"] for call in hub.info_calls)

    monkeypatch.setitem(dl.PINNED_SHA256, name, "e" * 64)  # a wrong pin fails even if the hub agrees
    hub.sums[path] = right
    with pytest.raises(DownloadError, match="checksum mismatch"):
        dl.download_hub("egotraj", [name], dest=tmp_path / "again", progress=False)


@pytest.mark.parametrize(
    "error",
    [
        LocalEntryNotFoundError("cannot reach the hub and the file is not in the cache"),
        OfflineModeIsEnabled("HF_HUB_OFFLINE is set"),
        _http_connect_error(),
    ],
    ids=["local-entry-not-found", "offline-mode", "connect-error"],
)
@pytest.mark.parametrize("stage", ["metadata", "file"])
def test_hub_offline_gives_manual_alternative(hub: _FakeHub, tmp_path: Path, error, stage):
    if stage == "metadata":
        hub.info_error = error
    else:
        hub.fetch_error = error
    dest = tmp_path / "t2fpv"
    with pytest.raises(DownloadError) as info:
        dl.download_hub("t2fpv", dest=dest, progress=False)
    message = str(info.value)
    assert "ZoeyLIU1999/EgoTraj-Bench" in message
    assert "by hand" in message and str(dest) in message and "EGOTRAJ_BENCH_DATA" in message
    assert not dest.exists() or list(dest.iterdir()) == []


def test_hub_offline_keeps_files_already_present(hub: _FakeHub, tmp_path: Path):
    dl.download_hub("egotraj", dest=tmp_path, progress=False)
    hub.info_error = OfflineModeIsEnabled("HF_HUB_OFFLINE is set")
    assert dl.download_hub("egotraj", dest=tmp_path, progress=False) == tmp_path
    with pytest.raises(DownloadError):
        dl.download_hub("egotraj", dest=tmp_path, force=True, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(dl.HUB_FILES["egotraj"])


def test_hub_missing_from_repo(hub: _FakeHub, tmp_path: Path):
    del hub.sums["L2-processed/T2FPV-ETH/t2fpv_eth_val.npz"]
    with pytest.raises(DownloadError, match="t2fpv_eth_val.npz"):
        dl.download_hub("t2fpv", ["t2fpv_eth_val.npz"], dest=tmp_path, progress=False)


def test_hub_rejects_unknown_source_and_file(tmp_path: Path):
    with pytest.raises(UnknownIdError):
        dl.download_hub("eth_ucy", dest=tmp_path)
    with pytest.raises(UnknownIdError, match="egotraj_tbd_train.npz"):
        dl.download_hub("egotraj", ["egotraj_tbd_training.npz"], dest=tmp_path)


def test_download_fold_id_asks_for_exactly_that_fold(hub: _FakeHub, tmp_path: Path, monkeypatch):
    monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path))
    folder = dl.download("T2FPV-ETH-Hotel-v0", progress=False)
    assert folder == tmp_path / "t2fpv"
    expected = [f"L2-processed/T2FPV-ETH/t2fpv_hotel_{split}.npz" for split in ("train", "val", "test")]
    assert hub.info_calls[0]["paths"] == expected
    assert hub.fetched == expected
    assert sorted(p.name for p in folder.iterdir()) == sorted(Path(p).name for p in expected)


@pytest.mark.parametrize(
    ("name", "call"),
    [
        ("eth_ucy", ("eth_ucy", None)),
        ("egotraj", ("egotraj", None)),
        ("t2fpv", ("t2fpv", None)),
        ("EgoTraj-TBD-v0", ("egotraj", None)),
        ("T2FPV-ETH-v0", ("t2fpv", None)),
        ("T2FPV-ETH-Zara1-v0", ("t2fpv", ["t2fpv_zara1_train.npz", "t2fpv_zara1_val.npz", "t2fpv_zara1_test.npz"])),
        ("ETH-UCY-v0", ("eth_ucy", None)),
        ("ETH-UCY-Univ-v0", ("eth_ucy", None)),
        ("EgoSim-ETH-Hotel-v0", ("eth_ucy", None)),
    ],
)
def test_download_dispatch(name: str, call, monkeypatch):
    calls = []
    monkeypatch.setattr(dl, "download_eth_ucy", lambda **kw: calls.append(("eth_ucy", None, kw)))
    monkeypatch.setattr(
        dl, "download_hub", lambda source, files=None, **kw: calls.append((source, files, kw))
    )
    dl.download(name, progress=False)
    assert calls == [(*call, {"progress": False})]


@pytest.mark.parametrize(
    "name", ["Nope-v0", "T2FPV-ETH-Moon-v0", "ETH-UCY-Zara3-v0", "EgoTraj-TBD", "ETH_UCY", "egotraj-tbd-v0"]
)
def test_download_unknown_id(name: str):
    with pytest.raises(UnknownIdError) as info:
        dl.download(name)
    message = str(info.value)
    assert repr(name) in message
    for known in ("eth_ucy", "EgoTraj-TBD-v0", "T2FPV-ETH-Hotel-v0", "ETH-UCY-v0"):
        assert known in message


def test_sources_describe_every_source():
    assert set(dl.SOURCES) == {"eth_ucy", "egotraj", "t2fpv"}
    assert all(isinstance(text, str) and text for text in dl.SOURCES.values())
