"""``sfdia.io.remote``: locations, glob expansion, storage options, local copies, uploads that are
never half a file, the model cache keyed by content, and the errors of a bad URL."""

from __future__ import annotations

import hashlib
import json
import uuid
from pathlib import Path

import fsspec
import pytest
from fsspec.implementations.memory import MemoryFileSystem
from fsspec.registry import _registry

from sfdia.errors import DataError
from sfdia.io import remote
from sfdia.io.atomic import write_text_atomic
from sfdia.io.formats import read_table, write_table
from sfdia.synthetic import synthetic_table


@pytest.fixture
def mem():
    """(the memory file system, a fresh root path, its URL), removed after."""
    fs = fsspec.filesystem("memory")
    root = f"/r{uuid.uuid4().hex[:10]}"
    yield fs, root, f"memory:/{root}"
    if fs.exists(root):
        fs.rm(root, recursive=True)
    remote.set_storage_options(None)


def test_locations_keep_urls_as_written_and_paths_as_paths():
    assert remote.location("s3://b/logs/a.blf") == "s3://b/logs/a.blf"  # Path would fold //
    assert remote.location("logs/a.blf") == Path("logs/a.blf")
    assert remote.is_url("simplecache::s3://b/k") and remote.is_url("file:///tmp/x")
    assert not remote.is_url("C:/logs/a.csv") and not remote.is_url(Path("s3://b"))
    u = "simplecache::s3://b/trucks/A/2024-01-01.blf"
    assert (remote.name(u), remote.suffix(u), remote.stem(u)) == ("2024-01-01.blf", ".blf",
                                                                  "2024-01-01")
    assert remote.parent(u) == "simplecache::s3://b/trucks/A"
    assert remote.name(remote.parent(u)) == "A"
    assert remote.parent("s3://b") == "s3://b"  # not above the bucket
    assert remote.join("s3://b/out/", "A", "x.parquet") == "s3://b/out/A/x.parquet"
    assert remote.join(Path("out"), "A", "x.parquet") == Path("out/A/x.parquet")
    assert remote.protocol(u) == "s3" and remote.protocol("memory://x") == "memory"
    assert remote.identity("file:///tmp/../tmp/x.csv") == remote.identity(Path("/tmp/x.csv"))
    assert remote.sidecar_of("s3://b/a.csv", ".meta.json") == "s3://b/a.csv.meta.json"


def test_storage_options_from_key_value_texts():
    got = remote.parse_storage_options(["anon=true", "endpoint_url=http://minio:9000",
                                        "client_kwargs.region_name=eu-west-1",
                                        "client_kwargs.retries=3", "token="])
    assert got == {"anon": True, "endpoint_url": "http://minio:9000", "token": "",
                   "client_kwargs": {"region_name": "eu-west-1", "retries": 3}}
    with pytest.raises(Exception, match="expected KEY=VALUE"):
        remote.parse_storage_options(["anon"])


class _OptsFS(MemoryFileSystem):
    """A memory store that keeps the options it was made with."""

    protocol = "sfdiaopts"

    def __init__(self, *args, **kwargs):
        self.kw = kwargs
        super().__init__(*args, **kwargs)


def test_storage_options_reach_the_target_file_system(monkeypatch, mem):
    monkeypatch.setitem(_registry, "sfdiaopts", _OptsFS)
    remote.set_storage_options({"anon": True, "client_kwargs": {"region_name": "x"}})
    fs, path = remote.filesystem("sfdiaopts://b/k.csv")
    assert fs.kw == {"anon": True, "client_kwargs": {"region_name": "x"}} and path.endswith("b/k.csv")
    cached, _ = remote.filesystem("simplecache::sfdiaopts://b/k.csv")
    assert cached.fs.kw == {"anon": True, "client_kwargs": {"region_name": "x"}}
    target, _ = remote.filesystem("simplecache::sfdiaopts://b/k.csv", write=True)
    assert isinstance(target, _OptsFS)  # outputs go to the store, not through the cache


def test_a_glob_expands_to_urls_written_as_the_pattern(mem):
    fs, root, url = mem
    for n in ("b.blf", "a.blf", "c.asc", "sub/d.blf"):
        fs.pipe_file(f"{root}/logs/{n}", b"x")
    assert remote.expand(f"{url}/logs/*.blf") == [f"{url}/logs/a.blf", f"{url}/logs/b.blf"]
    assert remote.expand(f"{url}/logs/**/*.blf")[-1] == f"{url}/logs/sub/d.blf"
    assert remote.expand(f"simplecache::{url}/logs/?.asc") == [f"simplecache::{url}/logs/c.asc"]
    assert remote.expand(f"{url}/logs/none.blf") == [f"{url}/logs/none.blf"]  # no pattern
    with pytest.raises(DataError, match=r"/logs/\*\.trc: matches no file"):
        remote.expand(f"{url}/logs/*.trc")


def test_local_copies_fetch_once_with_the_sidecar_and_leave_nothing(mem, tmp_path):
    fs, root, url = mem
    tab = synthetic_table(50, 5.0, seed=3)
    tab.meta["vehicle"] = "A7"
    write_table(tab, f"{url}/in/trip.csv")  # uploaded with its sidecar
    assert fs.exists(f"{root}/in/trip.csv.meta.json")
    data = fs.cat_file(f"{root}/in/trip.csv")
    with remote.LocalCopies() as copies:
        assert copies.sha256(f"{url}/in/trip.csv") == hashlib.sha256(data).hexdigest()
        local = copies.path(f"{url}/in/trip.csv")
        assert local.name == "trip.csv" and local.read_bytes() == data
        back = read_table(local)  # the sidecar beside it: the metadata comes back
        assert back.meta["vehicle"] == "A7" and back.frame.equals(read_table(local).frame)
        assert copies.path(tmp_path) == tmp_path  # a local path is used where it is
        folder = local.parent.parent
    assert not folder.exists()
    with remote.LocalCopies(keep=False) as copies:  # hashed as a stream, nothing stored
        copies.sha256(f"{url}/in/trip.csv")
        assert copies._root is None


def test_an_upload_that_fails_leaves_the_old_object_and_no_temporary(mem, monkeypatch):
    fs, root, url = mem
    write_text_atomic(f"{url}/out/s.json", "old")
    monkeypatch.setattr(MemoryFileSystem, "mv", lambda self, a, b, **kw: 1 / 0)
    with pytest.raises(DataError, match=rf"^{url}/out/s.json: cannot write there"):
        write_text_atomic(f"{url}/out/s.json", "new")
    assert fs.cat_file(f"{root}/out/s.json") == b"old"
    assert fs.find(root) == [f"{root}/out/s.json"]  # the temporary name is gone


def test_an_object_store_gets_one_put_and_no_move(mem, monkeypatch):
    fs, root, url = mem
    monkeypatch.setattr(remote, "OBJECT_STORES", frozenset({"memory"}))
    moves = []
    monkeypatch.setattr(MemoryFileSystem, "mv", lambda self, a, b, **kw: moves.append(a))
    write_text_atomic(f"{url}/out/s.json", "{}")
    assert fs.cat_file(f"{root}/out/s.json") == b"{}" and moves == []


def test_output_records_read_at_a_url_and_from_a_csv_sidecar(mem, tmp_path):
    """``--resume`` reads the record of a Parquet output from its footer and of a CSV from its
    sidecar; a CSV edited since its sidecar was written has no record (it is made again)."""
    from sfdia.evaluation.fleet_validate import output_record

    fs, root, url = mem
    tab = synthetic_table(40, 5.0, seed=4)
    tab.meta["validate_job"] = {"format": "sfdia-validate-job/1", "key": "k1"}
    for where in (f"{url}/o.parquet", f"{url}/o.csv", tmp_path / "o.csv", f"{url}/o.mf4"):
        write_table(tab, where)
        assert output_record(where) == tab.meta["validate_job"], where
    fs.pipe_file(f"{root}/o.csv", fs.cat_file(f"{root}/o.csv") + b"1,2,3,4,5,6,7\n")
    assert output_record(f"{url}/o.csv") is None
    assert output_record(f"{url}/none.parquet") is None


def test_a_remote_folder_is_fetched_once_into_a_cache_named_by_its_content(mem, tmp_path,
                                                                         monkeypatch):
    fs, root, url = mem
    monkeypatch.setenv("SFDIA_CACHE_DIR", str(tmp_path / "cache"))
    fs.pipe_file(f"{root}/m/manifest.json", b'{"a": 1}')
    fs.pipe_file(f"{root}/m/networks.npz", b"arrays")
    calls = []
    real = remote.fetch
    monkeypatch.setattr(remote, "fetch", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    got = remote.fetch_folder(f"{url}/m", ("manifest.json", "networks.npz"), "models")
    assert got.sha256 == hashlib.sha256(b'{"a": 1}arrays').hexdigest()
    assert got.path == tmp_path / "cache" / "models" / got.sha256
    assert (got.path / "networks.npz").read_bytes() == b"arrays"
    assert remote.fetch_folder(f"{url}/m", ("manifest.json", "networks.npz"), "models") == got
    assert len(calls) == 2  # once per file, once per process
    assert [p.name for p in (tmp_path / "cache" / "models").iterdir()] == [got.sha256]
    fs.pipe_file(f"{root}/m/networks.npz", b"other")
    monkeypatch.setattr(remote, "_FOLDERS", {})  # a new process
    new = remote.fetch_folder(f"{url}/m", ("manifest.json", "networks.npz"), "models")
    assert new.sha256 != got.sha256 and got.path.is_dir() and new.path.is_dir()
    with pytest.raises(DataError, match=rf"{url}/x/manifest.json: no such file"):
        remote.fetch_folder(f"{url}/x", ("manifest.json",), "models")


def test_a_model_directory_at_a_url_loads_as_the_local_one(mem, tmp_path, monkeypatch,
                                                           small_hdde9_model):
    from sfdia.errors import ModelError
    from sfdia.evaluation.apply import model_identity
    from sfdia.training import load_model, save_model

    fs, root, url = mem
    monkeypatch.setenv("SFDIA_CACHE_DIR", str(tmp_path / "cache"))
    d = save_model(small_hdde9_model, tmp_path / "model")
    for p in d.iterdir():
        fs.pipe_file(f"{root}/model/{p.name}", p.read_bytes())
    local, there = model_identity(d), model_identity(f"{url}/model")
    assert there == {**local, "path": f"{url}/model"}
    m = load_model(f"{url}/model")
    assert m.config.names == small_hdde9_model.config.names
    with pytest.raises(ModelError, match=rf"^{url}/nomodel: cannot fetch the model directory"):
        load_model(f"{url}/nomodel")


def test_check_writable_probes_and_leaves_nothing(mem):
    fs, root, url = mem
    fs.pipe_file(f"{root}/out/a.parquet", b"x")
    remote.check_writable(f"{url}/out", directory=True)
    remote.check_writable(f"{url}/new/s.json")
    with pytest.raises(DataError, match="is a directory"):
        remote.check_writable(f"{url}/out")
    with pytest.raises(DataError, match="exists and is not a directory"):
        remote.check_writable(f"{url}/out/a.parquet", directory=True)
    assert fs.find(root) == [f"{root}/out/a.parquet"]


def test_an_error_about_a_local_copy_names_the_url(tmp_path):
    with pytest.raises(DataError) as err, remote.reported_as(tmp_path / "x.csv", "s3://b/x.csv"):
        raise DataError(f"{tmp_path / 'x.csv'}: no samples")
    assert str(err.value) == "s3://b/x.csv: no samples"


def test_storage_errors_become_one_data_error_naming_the_url():
    for exc, text in ((FileNotFoundError("k"), "no such file"),
                      (PermissionError("AccessDenied"), "permission denied (AccessDenied)"),
                      (RuntimeError("Unable to locate credentials"),
                       "cannot read it (RuntimeError: Unable to locate credentials)")):
        with pytest.raises(DataError) as err, remote.storage_errors("s3://b/k", "read it"):
            raise exc
        assert str(err.value) == f"s3://b/k: {text}"
    assert json.dumps(remote.storage_options()) == "{}"


def test_a_file_named_in_a_document_resolves_against_its_folder():
    assert remote.resolve("memory://b/scn", "../logs/a.csv") == "memory://b/logs/a.csv"
    assert remote.resolve("s3://b/x/y", "./z/../a.csv") == "s3://b/x/y/a.csv"
    assert remote.resolve("s3://b", "../../a.csv") == "s3://b/a.csv"  # never above the bucket
    assert remote.resolve("s3://b/x", "gs://c/a.csv") == "gs://c/a.csv"
    assert remote.resolve("s3://b/x", "/data/a.csv") == Path("/data/a.csv")
    assert remote.resolve(Path("/d/scn"), "../a.csv") == Path("/d/scn/../a.csv")  # as before
    assert remote.resolve(Path("/d"), "s3://b/a.csv") == "s3://b/a.csv"


def test_shared_copies_fetch_a_file_once_and_delete_it_at_the_end(mem, monkeypatch, tmp_path):
    fs, root, url = mem
    fs.pipe_file(f"{root}/a.parquet", b"x" * 10)
    fetched: list[str] = []
    real = remote.fetch
    monkeypatch.setattr(remote, "fetch", lambda u, d, also=None: (fetched.append(u),
                                                                  real(u, d, also))[1])
    with remote.shared_copies():
        with remote.local_copy(f"{url}/a.parquet") as a:
            pass
        with remote.local_copy(f"{url}/a.parquet") as b:
            assert a == b and b.read_bytes() == b"x" * 10
    assert fetched == [f"{url}/a.parquet"] and not a.exists()
    with remote.local_copy(f"{url}/a.parquet") as c:  # outside: fetched for the read alone
        assert c.exists()
    assert not c.exists() and len(fetched) == 2
    with pytest.raises(DataError, match=f"^{url}/none.parquet: no such file"):
        with remote.local_copy(f"{url}/none.parquet"):
            pass


def test_an_upload_into_a_fetched_folder_makes_the_next_read_fetch_it_again(mem, tmp_path,
                                                                           monkeypatch):
    fs, root, url = mem
    monkeypatch.setenv("SFDIA_CACHE_DIR", str(tmp_path / "cache"))
    fs.pipe_file(f"{root}/m/a.txt", b"old")
    first = remote.fetch_folder(f"{url}/m", ["a.txt"], "t")
    assert remote.fetched_folder(f"{url}/m", ["a.txt"]) == first
    (tmp_path / "new.txt").write_bytes(b"new")
    remote.upload(tmp_path / "new.txt", f"{url}/m/a.txt")
    assert remote.fetched_folder(f"{url}/m", ["a.txt"]) is None
    again = remote.fetch_folder(f"{url}/m", ["a.txt"], "t")
    assert (again.path / "a.txt").read_bytes() == b"new" and again.sha256 != first.sha256
