"""``sfdia train``, ``tune``, ``evaluate`` and ``info`` with fsspec URLs (``memory://``): the
logs, the model, the scenario, its data and every output at URLs give the model and the results
of the same run on local paths; the manifest records the URLs; the manifest is uploaded last and
a tune in place uploads it alone; bad URLs are one line naming them; no temporary file is left;
a run on local paths never imports fsspec."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

import fsspec
import numpy as np
import pytest

from sfdia.cli import main
from sfdia.io import remote
from sfdia.io.formats import write_table
from sfdia.provenance import without_run_details
from sfdia.signals import config_to_toml
from sfdia.synthetic import synthetic_config, synthetic_table

SRC = str(Path(__file__).resolve().parents[2] / "src")

#: a one-point search (tests/cli/test_train_crossfit.py): every training takes a second
FAST = ["--E1", "0.3", "--E2", "0.5", "--lambda", "0.8", "--no-feature-search"]

STEP = """
[data]
file = "{file}"
rate_hz = 5.0
[[fault]]
sensor = "FUELP"
mode = "step"
start_s = 200.0
amplitude_pct_range = 50
"""

SWEEP = """
[data]
file = "{file}"
rate_hz = 5.0
[sweep]
sensors = ["FUELP"]
modes = ["step"]
amplitudes_pct_range = [50]
signs = [1]
onsets = 1
first_onset_s = 200.0
last_onset_s = 200.0
window_s = 120.0
"""


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """Local logs (two vehicles' folders), their configuration and a model trained on them."""
    d = tmp_path_factory.mktemp("urls")
    (d / "cfg.toml").write_text(config_to_toml(synthetic_config()))
    for n, (car, seed) in enumerate((("car1", 61), ("car1", 62), ("car2", 63), ("car2", 64))):
        write_table(synthetic_table(900, 5.0, seed=seed), d / "logs" / car / f"train{n}.parquet")
    write_table(synthetic_table(500, 5.0, seed=65), d / "logs" / "car1" / "val0.csv")
    write_table(synthetic_table(500, 5.0, seed=66), d / "logs" / "car2" / "val1.parquet")
    write_table(synthetic_table(600, 5.0, seed=23), d / "logs" / "test.parquet")
    assert train(d, local_logs(d, "train"), local_logs(d, "val"), d / "model") == 0
    return d


def local_logs(d: Path, kind: str) -> list[str]:
    return [str(p) for p in sorted((d / "logs").rglob(f"{kind}*")) if not p.name.endswith(
        ".json")]


def train(d: Path, data: list[str], val: list[str], out, *extra: str) -> int:
    return main(["train", *data, *[x for v in val for x in ("--val", v)], "--config",
                 str(d / "cfg.toml"), "--out", str(out), *FAST, *extra])


@pytest.fixture
def mem(work, tmp_path, monkeypatch):
    """A fresh prefix of the in-memory store holding the logs (``URL/logs/…``), its URL; this
    process's temporary folder redirected to an empty one (to see that nothing is left there)
    and the model cache in the test's folder."""
    fs = fsspec.filesystem("memory")
    root = f"/sfdia-{uuid.uuid4().hex[:10]}"
    for p in sorted((work / "logs").rglob("*")):
        if p.is_file():
            fs.pipe_file(f"{root}/logs/{p.relative_to(work / 'logs').as_posix()}",
                         p.read_bytes())
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.setenv("SFDIA_CACHE_DIR", str(tmp_path / "cache"))
    yield fs, root, f"memory:/{root}"
    assert list(tmp.iterdir()) == []  # no temporary copy or output left behind
    if fs.exists(root):
        fs.rm(root, recursive=True)


def put_model(fs, local: Path, root: str) -> None:
    for p in local.iterdir():
        fs.pipe_file(f"{root}/{p.name}", p.read_bytes())


def arrays(data: bytes | Path) -> dict[str, np.ndarray]:
    import io

    src = io.BytesIO(data) if isinstance(data, bytes) else data
    with np.load(src) as z:
        return {k: z[k] for k in z.files}


def assert_same_model(local: Path, fs, root: str) -> dict:
    """The model at ``root`` has the local model's arrays and thresholds; its manifest."""
    a, b = arrays(local / "networks.npz"), arrays(fs.cat_file(f"{root}/networks.npz"))
    assert sorted(a) == sorted(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    ma = json.loads((local / "manifest.json").read_text())
    mb = json.loads(fs.cat_file(f"{root}/manifest.json"))
    assert ma["thresholds"] == mb["thresholds"]
    assert ma["networks"] == mb["networks"] and ma["scaling"] == mb["scaling"]
    return mb


def test_train_from_url_logs_to_a_url_model_is_the_local_model(work, mem, monkeypatch):
    fs, root, url = mem
    order: list[str] = []
    real = remote.upload
    monkeypatch.setattr(remote, "upload", lambda local, u: (order.append(u), real(local, u)))
    assert train(work, [f"{url}/logs/car*/train*.parquet"],
                 [f"{url}/logs/car1/val0.csv", f"{url}/logs/car2/val1.parquet"],
                 f"{url}/model") == 0
    mf = assert_same_model(work / "model", fs, f"{root}/model")
    assert mf["training"]["train_files"] == [f"{url}/logs/car{1 + n // 2}/train{n}.parquet"
                                             for n in range(4)]
    assert mf["training"]["val_files"] == [f"{url}/logs/car1/val0.csv",
                                           f"{url}/logs/car2/val1.parquet"]
    # the manifest last: a reader that finds it finds the networks it describes
    assert order == [f"{url}/model/networks.npz", f"{url}/model/manifest.json"]
    assert sorted(fs.ls(f"{root}/model", detail=False)) == [f"{root}/model/manifest.json",
                                                            f"{root}/model/networks.npz"]


def test_cross_fit_by_folder_groups_url_logs_by_their_prefix(work, mem, tmp_path):
    fs, root, url = mem
    data, val = local_logs(work, "train"), local_logs(work, "val")
    by = ["--cross-fit", "2", "--cross-fit-by", "folder"]
    assert train(work, data, val, tmp_path / "local", *by) == 0
    assert train(work, [f"{url}/logs/car*/train*.parquet"],
                 [f"{url}/logs/car1/val0.csv", f"{url}/logs/car2/val1.parquet"],
                 f"{url}/m", *by) == 0
    mf = assert_same_model(tmp_path / "local", fs, f"{root}/m")
    groups = mf["training"]["cross_fit"]["groups"]
    local_groups = json.loads((tmp_path / "local" / "manifest.json").read_text()
                              )["training"]["cross_fit"]["groups"]
    # one vehicle's folder per group, its logs named by their URLs
    assert [[p.replace(f"{url}/logs/", "") for p in g] for g in groups] == \
        [[str(Path(p).relative_to(work / "logs")) for p in g] for g in local_groups]
    assert sorted(len({p.rsplit("/", 1)[0] for p in g}) for g in groups) == [1, 1]


def test_tune_at_a_url_rewrites_only_the_manifest(work, mem, tmp_path, capsys):
    fs, root, url = mem
    untuned = tmp_path / "untuned"
    assert train(work, local_logs(work, "train"), local_logs(work, "val"), untuned,
                 "--no-tune") == 0
    put_model(fs, untuned, f"{root}/model")
    npz_before = fs.cat_file(f"{root}/model/networks.npz")
    val = ["--val", str(work / "logs" / "car1" / "val0.csv"), "--slow-factor", "1.5"]
    assert main(["tune", "--model", str(untuned), *val]) == 0
    assert main(["tune", "--model", f"{url}/model", "--val", f"{url}/logs/car1/val0.csv",
                 "--slow-factor", "1.5"]) == 0
    assert_same_model(untuned, fs, f"{root}/model")
    assert fs.cat_file(f"{root}/model/networks.npz") == npz_before  # one put: the manifest
    # this process read the model before the tune: it reads the tuned one now
    capsys.readouterr()
    assert main(["info", "--json", f"{url}/model"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["thresholds"] == json.loads((untuned / "manifest.json").read_text()
                                             )["thresholds"]


def test_evaluate_scenario_data_and_outputs_at_urls_give_the_local_result(work, mem,
                                                                         tmp_path):
    fs, root, url = mem
    put_model(fs, work / "model", f"{root}/model")
    (tmp_path / "s.toml").write_text(STEP.format(file=work / "logs" / "test.parquet"))
    # a relative file in a scenario at a URL: from the scenario's URL "folder"
    fs.pipe_file(f"{root}/scn/s.toml", STEP.format(file="../logs/test.parquet").encode())
    assert main(["evaluate", "--model", str(work / "model"), "--scenario",
                 str(tmp_path / "s.toml"), "--json", str(tmp_path / "r.json"), "--plots",
                 str(tmp_path / "plots")]) == 0
    assert main(["evaluate", "--model", f"{url}/model", "--scenario", f"{url}/scn/s.toml",
                 "--json", f"{url}/out/r.json", "--plots", f"{url}/out/plots"]) == 0
    a = json.loads((tmp_path / "r.json").read_text())
    b = json.loads(fs.cat_file(f"{root}/out/r.json"))
    assert a["faults"][0]["accommodated_s"] is not None
    assert without_run_details(a) == without_run_details(b)
    assert b["provenance"]["scenario"]["data"]["file"] == f"{url}/logs/test.parquet"
    assert sorted(p.rsplit("/", 1)[1] for p in fs.ls(f"{root}/out/plots", detail=False)) == \
        sorted(p.name for p in (tmp_path / "plots").iterdir())


def test_evaluate_many_scenarios_and_a_sweep_at_urls(work, mem, tmp_path):
    fs, root, url = mem
    put_model(fs, work / "model", f"{root}/model")
    data = f"{url}/logs/test.parquet"
    for name, body in (("step", STEP), ("sweep", SWEEP)):
        (tmp_path / "scn").mkdir(exist_ok=True)
        (tmp_path / "scn" / f"{name}.toml").write_text(
            body.format(file=work / "logs" / "test.parquet"))
        fs.pipe_file(f"{root}/scn/{name}.toml", body.format(file=data).encode())
    assert main(["evaluate", "--model", str(work / "model"), str(tmp_path / "scn"), "--out",
                 str(tmp_path / "out"), "--cases", str(tmp_path / "cases")]) == 0
    assert main(["evaluate", "--model", f"{url}/model", f"{url}/scn", "--out", f"{url}/out",
                 "--cases", f"{url}/cases", "--summary", f"{url}/batch.json", "--plots",
                 f"{url}/plots"]) == 0
    assert sorted(p.removeprefix(f"{root}/plots/") for p in fs.find(f"{root}/plots")) == \
        ["step/FUELP.png", "step/FUELP_fault0.png", "step/PRES.png", "step/TEMP.png",
         "sweep/sweep_FUELP.png"]
    for name in ("step.json", "sweep.json", "sweep.csv"):
        assert fs.exists(f"{root}/out/{name}"), name
    for name in ("step.json", "sweep.json"):
        # the same document, the log named by its URL where the local run names its path
        a = json.loads((tmp_path / "out" / name).read_text().replace(
            json.dumps(str(work / "logs" / "test.parquet")), json.dumps(data)))
        b = json.loads(fs.cat_file(f"{root}/out/{name}"))
        assert without_run_details(a) == without_run_details(b), name
    assert data in json.dumps(without_run_details(b))
    assert fs.cat_file(f"{root}/out/sweep.csv") == (tmp_path / "out" / "sweep.csv").read_bytes()
    assert sorted(p.rsplit("/", 1)[1] for p in fs.find(f"{root}/cases")) == \
        sorted(p.name for p in (tmp_path / "cases").rglob("*.json"))
    summary = json.loads(fs.cat_file(f"{root}/batch.json"))
    assert [s["status"] for s in summary["scenarios"]] == ["ok", "ok"]


def test_info_on_a_url_shows_the_local_model_and_data(work, mem, capsys):
    fs, root, url = mem
    put_model(fs, work / "model", f"{root}/model")
    capsys.readouterr()
    assert main(["info", "--json", str(work / "model")]) == 0
    local = json.loads(capsys.readouterr().out)
    assert main(["info", "--json", f"{url}/model"]) == 0
    assert json.loads(capsys.readouterr().out) == local
    assert main(["info", f"{url}/model"]) == 0
    out = capsys.readouterr()
    assert f"model {url}/model" in out.out and out.err == ""
    assert main(["info", "--json", str(work / "logs" / "test.parquet")]) == 0
    local = json.loads(capsys.readouterr().out)
    assert main(["info", "--json", f"{url}/logs/test.parquet"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["file"] == f"{url}/logs/test.parquet"
    assert got["channels"] == local["channels"] and got["samples"] == local["samples"]


MISSING = "the sfdiamissing:// protocol needs a package that is not installed (Install sfdia-"


@pytest.mark.parametrize("command, where, url, expected", [
    ("train", "data", "foo://b/x.parquet", "foo://b/x.parquet: unknown protocol 'foo'"),
    ("train", "data", "sfdiamissing://b/x.parquet", f"sfdiamissing://b/x.parquet: {MISSING}"),
    ("train", "data", "MEM/logs/none.parquet", "MEM/logs/none.parquet: no such file"),
    ("train", "val", "MEM/logs/*.mf4", "MEM/logs/*.mf4: matches no file"),
    ("train", "data", "sfdiadeny://b/x.parquet", "sfdiadeny://b/x.parquet: permission denied "
     "(AccessDenied"),
    ("train", "out", "sfdiadeny://b/m", "--out sfdiadeny://b/m: permission denied"),
    ("train", "out", "MEM/other", "--out MEM/other: exists and is not a model directory"),
    ("tune", "model", "MEM/nomodel", "MEM/nomodel: cannot fetch the model directory "
     "(MEM/nomodel/manifest.json: no such file)"),
    ("tune", "val", "MEM/logs/none*.csv", "MEM/logs/none*.csv: matches no file"),
    ("evaluate", "model", "foo://b/m", "foo://b/m: cannot fetch the model directory "
     "(foo://b/m/manifest.json: unknown protocol 'foo'"),
    ("evaluate", "scenario", "MEM/none.toml", "MEM/none.toml: no such scenario file"),
    ("evaluate", "data", "MEM/logs/none.parquet", "MEM/s.toml: data.file: no such data file "
     "'MEM/logs/none.parquet'"),
    ("evaluate", "json", "sfdiamissing://b/r.json", f"--json sfdiamissing://b/r.json: "
     f"{MISSING}"),
    ("evaluate", "out", "sfdiadeny://b/out", "--out sfdiadeny://b/out: permission denied"),
    ("info", "target", "MEM/logs/none.parquet", "MEM/logs/none.parquet: no such file"),
    ("info", "target", "sfdiadeny://b/m", "sfdiadeny://b/m: permission denied"),
    ("train", "option", "anon", "--storage-option anon: expected KEY=VALUE"),
])
def test_a_bad_url_is_one_line_naming_it(work, mem, bad_protocols, capsys, command, where,
                                         url, expected):
    fs, root, murl = mem
    url, expected = url.replace("MEM", murl), expected.replace("MEM", murl)
    log = f"{murl}/logs/car1/train0.parquet"
    put_model(fs, work / "model", f"{root}/model")
    fs.pipe_file(f"{root}/other/notes.txt", b"not a model")
    if command == "train":
        argv = ["train", url if where == "data" else log, "--val",
                url if where == "val" else f"{murl}/logs/car1/val0.csv", "--config",
                str(work / "cfg.toml"), "--out", url if where == "out" else f"{murl}/new",
                *FAST, *(["--storage-option", url] if where == "option" else [])]
    elif command == "tune":
        argv = ["tune", "--model", url if where == "model" else f"{murl}/model", "--val",
                url if where == "val" else f"{murl}/logs/car1/val0.csv"]
    elif command == "evaluate":
        fs.pipe_file(f"{root}/s.toml", STEP.format(
            file=url if where == "data" else f"{murl}/logs/test.parquet").encode())
        scenario = url if where == "scenario" else f"{murl}/s.toml"
        if where == "out":  # many scenarios
            fs.pipe_file(f"{root}/t.toml", fs.cat_file(f"{root}/s.toml"))
            argv = ["evaluate", "--model", f"{murl}/model", scenario, f"{murl}/t.toml",
                    "--out", url]
        else:
            argv = ["evaluate", "--model", url if where == "model" else f"{murl}/model",
                    "--scenario", scenario,
                    "--json", url if where == "json" else f"{murl}/r.json"]
    else:
        argv = ["info", url]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"sfdia: error: {expected}"), err
    for out in ("new", "r.json", "out"):
        assert not fs.exists(f"{root}/{out}")


def test_local_paths_never_import_fsspec(work, tmp_path):
    (tmp_path / "s.toml").write_text(STEP.format(file=work / "logs" / "test.parquet"))
    code = f"""
import sys
from sfdia.cli import main
d = {str(work)!r}
t = {str(tmp_path)!r}
assert main(["train", d + "/logs/car1/train0.parquet", "--val", d + "/logs/car1/val0.csv",
             "--config", d + "/cfg.toml", "--out", t + "/m", *{FAST!r}]) == 0
assert main(["tune", "--model", t + "/m", "--val", d + "/logs/car1/val0.csv"]) == 0
assert main(["evaluate", "--model", t + "/m", "--scenario", t + "/s.toml", "--json",
             t + "/r.json", "--plots", t + "/plots"]) == 0
assert main(["info", t + "/m"]) == 0
print("FSSPEC", any(m == "fsspec" or m.startswith("fsspec.") for m in sys.modules))
"""
    env = {**os.environ, "PYTHONPATH": SRC, "SFDIA_QUIET": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout
    assert out.strip().splitlines()[-1] == "FSSPEC False"
