"""``sfdia validate`` with fsspec URLs: logs, the model, ``--out``, ``--summary`` and ``--plots``
in ``memory://`` (in process) give the tables and summaries of the run on local paths; ``--resume``
at a URL keeps what is up to date and redoes a changed log; ``file://`` URLs on the 2-worker
cluster give the tables of the in-process local run; nothing temporary is left behind."""

from __future__ import annotations

import hashlib
import json
import tempfile
import uuid
from pathlib import Path

import fsspec
import numpy as np
import pyarrow.parquet as pq
import pytest

from sfdia.cli import main
from sfdia.io.formats import read_table


def validate(fleet_dir: Path, logs: list, out, *extra: str) -> int:
    return main(["validate", "--model", str(fleet_dir / "model"), *map(str, logs), "--out",
                 str(out), "-q", *extra])


def logs_of(d: Path) -> list[Path]:
    return sorted(d.rglob("*.parquet"))


@pytest.fixture
def mem():
    """A fresh prefix of fsspec's in-memory store: (the file system, its URL), removed after."""
    fs = fsspec.filesystem("memory")
    root = f"/sfdia-{uuid.uuid4().hex[:10]}"
    yield fs, f"memory:/{root}"
    if fs.exists(root):
        fs.rm(root, recursive=True)


@pytest.fixture
def local_tmp(tmp_path, monkeypatch):
    """This process's temporary folder (``tempfile``), to check that nothing is left there; and
    the model cache of fetched model directories, in the test's folder."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    monkeypatch.setenv("SFDIA_CACHE_DIR", str(tmp_path / "cache"))
    return d


def put_tree(fs, local: Path, root: str) -> None:
    """Every file below ``local`` to ``root`` (a path of ``fs``), keeping the tree."""
    for p in sorted(local.rglob("*")):
        if p.is_file():
            fs.pipe_file(f"{root}/{p.relative_to(local).as_posix()}", p.read_bytes())


def get_tree(fs, root: str, local: Path) -> None:
    """Every object below ``root`` to the local folder ``local``."""
    for p in fs.find(root):
        dst = local / p[len(root):].lstrip("/")
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(fs.cat_file(p))


def table_digest(path: Path) -> str:
    """SHA-256 over a table's column names, units and values (not its metadata, which names
    where the log and the output were)."""
    tab = read_table(path)
    h = hashlib.sha256(json.dumps([tab.channels, tab.units], sort_keys=True).encode())
    h.update(np.ascontiguousarray(tab.t).tobytes())
    h.update(np.ascontiguousarray(tab.array(tab.channels)).tobytes())
    return h.hexdigest()


def _basenames(v):
    """Every text that names a file, as its last part: the runs compared read and write at
    different places."""
    if isinstance(v, dict):
        return {k: _basenames(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_basenames(x) for x in v]
    return v.rstrip("/").rsplit("/", 1)[-1] if isinstance(v, str) and "/" in v else v


def assert_same_outputs(a: Path, b: Path) -> None:
    """Every table below ``a`` equals the one of the same name below ``b``: values, units, and
    metadata up to where the files were (the record's key covers the output's name)."""
    names = sorted(p.relative_to(a) for p in a.rglob("*.parquet"))
    assert names and names == sorted(p.relative_to(b) for p in b.rglob("*.parquet"))
    for n in names:
        x, y = read_table(a / n), read_table(b / n)
        assert x.frame.equals(y.frame), n
        assert x.units == y.units
        mx, my = dict(x.meta), dict(y.meta)
        for m in (mx, my):
            m["validate_job"].pop("key")
            m["validate_job"]["summary"].pop("plots", None)
        assert _basenames(mx) == _basenames(my)


def names_only(doc: dict) -> list[dict]:
    """The files of a summary with their ``file`` as its name and no ``output``/``plots``."""
    return [{k: (Path(v).name if k == "file" else v) for k, v in f.items()
             if k not in ("output", "plots")} for f in doc["files"]]


def test_memory_urls_give_the_local_run_and_resume_there(fleet_dir, mem, tmp_path, local_tmp):
    fs, url = mem
    root = url.removeprefix("memory:/")
    put_tree(fs, fleet_dir / "logs", f"{root}/logs")
    put_tree(fs, fleet_dir / "model", f"{root}/model")
    logs = logs_of(fleet_dir / "logs")
    assert validate(fleet_dir, logs, tmp_path / "a", "--summary", str(tmp_path / "a.json")) == 0
    argv = ["validate", "--model", f"{url}/model", f"{url}/logs/log*.parquet", "--out",
            f"{url}/out", "-q"]
    assert main([*argv, "--summary", f"{url}/s.json", "--summary", f"{url}/s.parquet",
                 "--summary", f"{url}/fleet.html", "--summary", f"{url}/s.csv"]) == 0
    get_tree(fs, f"{root}/out", tmp_path / "b")
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads(fs.cat_file(f"{root}/s.json"))
    assert names_only(a) == names_only(b) and b["episodes"] == a["episodes"] >= 2
    assert [f["file"] for f in b["files"]] == [f"{url}/logs/log{i}.parquet" for i in range(6)]
    assert b["files"][0]["output"] == f"{url}/out/log0.validated.parquet"
    assert b["provenance"]["model"]["path"] == f"{url}/model"
    assert b["provenance"]["model"]["sha256"] == a["provenance"]["model"]["sha256"]
    with fs.open(f"{root}/s.parquet") as fh:
        assert [r["status"] for r in pq.read_table(fh).to_pylist()] == ["ok"] * 6
    assert fs.cat_file(f"{root}/fleet.html").startswith(b"<!DOCTYPE html>")
    assert json.loads(fs.cat_file(f"{root}/s.csv.meta.json"))["csv"] == "s.csv"
    meta = read_table(tmp_path / "b" / "log1.validated.parquet").meta
    assert meta["provenance"]["input"] == f"{url}/logs/log1.parquet"
    # --resume at the URL: a changed input and a lost output are redone, the rest is kept
    outs = {p: fs.store[p] for p in fs.find(f"{root}/out")}
    fs.pipe_file(f"{root}/logs/log0.parquet", fs.cat_file(f"{root}/logs/log4.parquet"))
    fs.rm(f"{root}/out/log2.validated.parquet")
    assert main([*argv, "--resume", "--summary", f"{url}/r.parquet"]) == 0
    with fs.open(f"{root}/r.parquet") as fh:
        rows = {Path(r["file"]).name: r["status"] for r in pq.read_table(fh).to_pylist()}
    assert rows == {"log0.parquet": "ok", "log1.parquet": "resumed", "log2.parquet": "ok",
                    "log3.parquet": "resumed", "log4.parquet": "resumed",
                    "log5.parquet": "resumed"}
    redone = sorted(Path(p).name for p in fs.find(f"{root}/out")
                    if outs.get(p) is not fs.store[p])
    assert redone == ["log0.validated.parquet", "log2.validated.parquet"]
    # nothing temporary left: no hidden upload in the store, no local copy in the temp folder
    assert not [p for p in fs.find(root) if Path(p).name.startswith(".")]
    assert list(local_tmp.iterdir()) == []


def test_by_vehicle_and_plots_from_urls(fleet_dir, mem, tmp_path, local_tmp):
    """Vehicles are the folders of the URLs; the scheme carries over their trips as with local
    paths; the plots are uploaded below a URL ``--plots``."""
    fs, url = mem
    root = url.removeprefix("memory:/")
    put_tree(fs, fleet_dir / "trucks", f"{root}/trucks")
    logs = logs_of(fleet_dir / "trucks")
    assert validate(fleet_dir, logs, tmp_path / "a", "--by-vehicle") == 0
    assert validate(fleet_dir, [f"{url}/trucks/*/*.parquet"], f"{url}/out", "--by-vehicle",
                    "--plots", f"{url}/plots", "--summary", f"{url}/s.json") == 0
    get_tree(fs, f"{root}/out", tmp_path / "b")
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    doc = json.loads(fs.cat_file(f"{root}/s.json"))
    assert [f["vehicle"] for f in doc["files"]] == ["A", "A", "B", "B"]
    plots = doc["files"][0]["plots"]
    assert plots and all(p.startswith(f"{url}/plots/A/2024-01-01/") for p in plots)
    assert all(fs.cat_file(p.removeprefix("memory:/"))[:4] == b"\x89PNG" for p in plots)
    assert list(local_tmp.iterdir()) == []


def test_every_log_format_reads_from_a_url(fleet_dir, mem, tmp_path, local_tmp):
    """CSV (with its sidecar), Parquet and an MF4 table fetched from a URL validate as the same
    files do locally."""
    from sfdia.io.formats import write_table

    fs, url = mem
    root = url.removeprefix("memory:/")
    tab = read_table(fleet_dir / "logs" / "log1.parquet")
    tab.meta["note"] = "kept"
    d = tmp_path / "in"
    for suf in (".csv", ".mf4", ".parquet"):
        write_table(tab, d / f"trip{suf[1:]}{suf}")
    assert (d / "tripcsv.csv.meta.json").is_file()
    put_tree(fs, d, f"{root}/in")
    local = sorted(p for p in d.iterdir() if not p.name.endswith(".json"))
    assert validate(fleet_dir, local, tmp_path / "a") == 0
    assert validate(fleet_dir, [f"{url}/in/{p.name}" for p in local], f"{url}/out") == 0
    get_tree(fs, f"{root}/out", tmp_path / "b")
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    meta = read_table(tmp_path / "b" / "tripcsv.validated.parquet").meta
    assert meta["input_meta"]["sidecar"] == f"{url}/in/tripcsv.csv.meta.json"
    assert list(local_tmp.iterdir()) == []


class _FanBus:
    """A stand-in bus: every frame sent goes to several python-can log writers."""

    def __init__(self, writers) -> None:
        self.writers = writers

    def send(self, msg, timeout=None) -> None:
        for w in self.writers:
            w.on_message_received(msg)

    def recv(self, timeout=None):
        return None


def test_every_can_log_format_reads_from_a_url(small_hdde9_model, mem, tmp_path, local_tmp):
    """One capture of the built-in engine as candump .log, .asc, .blf, .trc and a bus .mf4:
    validated from ``memory://`` exactly as from the local files (each format's reader gets a
    local copy of the same name)."""
    import can

    from sfdia.faults import Fault
    from sfdia.plant import EngineSimulator
    from sfdia.plant.engine_bus import EngineBus
    from sfdia.training import save_model

    fs, url = mem
    root = url.removeprefix("memory:/")
    model = save_model(small_hdde9_model, tmp_path / "model")
    d = tmp_path / "in"
    d.mkdir()
    sufs = (".log", ".asc", ".blf", ".trc", ".mf4")
    writers = [can.Logger(str(d / f"truck{s[1:]}{s}")) for s in sufs]
    sim = EngineSimulator("whtc", rate_hz=5.0, seed=3, ambient_kpa=101.3, duration_s=150)
    EngineBus(sim, _FanBus(writers), faults=[Fault("BP", "step", 100.0, amplitude=77.0)],
              speed=None, t0=1_700_000_000.0).run()
    for w in writers:
        w.stop()
    put_tree(fs, d, f"{root}/in")
    local = sorted(d.iterdir())
    argv = ["validate", "--model", str(model), "-q", "--source-address", "0"]
    assert main([*argv, *map(str, local), "--out", str(tmp_path / "a"), "--summary",
                 str(tmp_path / "a.json")]) == 0
    assert main([*argv, *(f"{url}/in/{p.name}" for p in local), "--out", f"{url}/out",
                 "--summary", f"{url}/s.json"]) == 0
    get_tree(fs, f"{root}/out", tmp_path / "b")
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads(fs.cat_file(f"{root}/s.json"))
    assert names_only(a) == names_only(b)
    assert all(any(e["sensor"] == "BP" and e.get("spn") == 102 for e in f["episodes"])
               for f in b["files"])
    assert list(local_tmp.iterdir()) == []


def test_file_urls_on_the_cluster_give_the_local_tables(fleet_dir, cluster, cluster_tmp,
                                                        tmp_path):
    """The workers open ``file://`` URLs themselves (fetch, validate, upload by a temporary
    name moved into place): the tables hash as those of the in-process run on local paths."""
    logs = logs_of(fleet_dir / "logs")
    assert validate(fleet_dir, logs, tmp_path / "a", "--summary", str(tmp_path / "a.json")) == 0
    out = (tmp_path / "b").as_uri()
    assert validate(fleet_dir, [(fleet_dir / "logs").as_uri() + "/*.parquet"], out,
                    "--summary", (tmp_path / "b.json").as_uri(), "--scheduler",
                    cluster.scheduler.address) == 0
    digests = {p.name: table_digest(p) for p in sorted((tmp_path / "a").iterdir())}
    assert len(digests) == 6
    assert {p.name: table_digest(p) for p in sorted((tmp_path / "b").iterdir())} == digests
    assert_same_outputs(tmp_path / "a", tmp_path / "b")
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert names_only(a) == names_only(b)
    assert b["files"][0]["file"] == (fleet_dir / "logs" / "log0.parquet").as_uri()
    assert b["provenance"]["execution"]["kind"] == "cluster"
    assert not [p for p in cluster_tmp.iterdir() if p.name.startswith("sfdia-")]
    assert not [p for p in (tmp_path / "b").iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("where, url, expected", [
    ("log", "foo://b/x.parquet", "foo://b/x.parquet: unknown protocol 'foo'"),
    ("log", "sfdiamissing://b/x.parquet", "sfdiamissing://b/x.parquet: the sfdiamissing:// "
     "protocol needs a package that is not installed (Install sfdia-no-such-backend"),
    ("log", "MEM/logs/none.parquet", "MEM/logs/none.parquet: no such file"),
    ("log", "MEM/logs/*.blf", "MEM/logs/*.blf: matches no file"),
    ("log", "MEM/logs", "MEM/logs: unsupported file type '(no suffix)'"),
    ("log", "sfdiadeny://b/x.parquet", "sfdiadeny://b/x.parquet: permission denied "
     "(AccessDenied"),
    ("out", "foo://b/out", "--out foo://b/out: unknown protocol 'foo'"),
    ("out", "sfdiadeny://b/out", "--out sfdiadeny://b/out: permission denied (AccessDenied"),
    ("summary", "sfdiamissing://b/s.json", "--summary sfdiamissing://b/s.json: the "
     "sfdiamissing:// protocol needs a package"),
    ("summary", "MEM/s.xlsx", "--summary MEM/s.xlsx: unsupported file type '.xlsx'"),
    ("model", "MEM/nomodel", "MEM/nomodel: cannot fetch the model directory (MEM/nomodel/"
     "manifest.json: no such file)"),
    ("option", "anon", "--storage-option anon: expected KEY=VALUE"),
])
def test_a_bad_url_is_one_line_naming_it(fleet_dir, mem, local_tmp, bad_protocols, capsys,
                                         where, url, expected):
    fs, murl = mem
    root = murl.removeprefix("memory:/")
    fs.pipe_file(f"{root}/logs/log0.parquet", (fleet_dir / "logs" / "log0.parquet").read_bytes())
    url, expected = url.replace("MEM", murl), expected.replace("MEM", murl)
    log = url if where == "log" else f"{murl}/logs/log0.parquet"
    argv = ["validate", "--model", url if where == "model" else str(fleet_dir / "model"), log,
            "--out", url if where == "out" else f"{murl}/out", "-q"]
    argv += {"summary": ["--summary", url], "option": ["--storage-option", url]}.get(where, [])
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sfdia: error: {expected}"), err
    assert not fs.exists(f"{root}/out") and list(local_tmp.iterdir()) == []


def test_s3_without_s3fs_names_the_package_and_the_extra(capsys, tmp_path):
    try:
        import s3fs  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("s3fs is installed here: the missing-backend message cannot show")
    assert main(["validate", "--model", str(tmp_path / "m"), "s3://bucket/logs/*.blf", "--out",
                 str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sfdia: error: s3://bucket/logs/*.blf: the s3:// "
                                               "protocol needs a package that is not installed")
    assert "s3fs" in err[0] and 'pip install "sfdia[cloud]"' in err[0]
