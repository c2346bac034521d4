"""The one model-file reader (:mod:`sb3_cacc.model_zip`, issue 28): every family's loader reads
through it with the classes it rebuilds, a missing, corrupt or foreign file is one line, and no
module of the package imports another's private helpers. Hand-made zips: no training here (the
families' round trips are ``test_save_load``, ``test_shared_policy``, ``test_nc``)."""

from __future__ import annotations

import ast
import json
import zipfile
from pathlib import Path

import pytest

import sb3_cacc
from sb3_cacc import model_io, model_zip
from sb3_cacc.matd3.serialization import safe_load
from sb3_cacc.model_zip import FORMAT, METADATA_NAME, WEIGHTS_NAME, read_entries
from sb3_cacc.nc.algo import load_nc_model
from sb3_cacc.registry import class_names

PACKAGE = Path(sb3_cacc.__file__).parent


def write_zip(path: Path, **entries: str | bytes) -> Path:
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in entries.items():
            zf.writestr(name.replace("__", "."), data)
    return path


def meta(algo: str = "MATD3", fmt: int = FORMAT) -> str:
    return json.dumps({"format": fmt, "algo": algo, "env_config": {"n_vehicles": 2}})


def bad_files(tmp: Path) -> dict[str, tuple[Path, str]]:
    """name -> (file, the start of its one-line message for a MATD3 reader)."""
    (tmp / "run").mkdir()
    (tmp / "run" / "model.zip").write_bytes(b"")
    (tmp / "junk.zip").write_bytes(b"PK\x03\x04 definitely not a zip archive")
    big = json.dumps({"format": FORMAT, "algo": "MATD3", "pad": "x" * model_zip.MAX_METADATA_BYTES})
    return {
        "missing": (tmp / "nope.zip", "model not found: "),
        "folder": (tmp / "run", f"{tmp / 'run'} is a folder, not a model zip (a run folder? pass RUN/model.zip)"),
        "not a zip": (tmp / "junk.zip", f"{tmp / 'junk.zip'} is not a valid sb3_cacc model zip (corrupt or not a zip"),
        "plain SB3": (write_zip(tmp / "sb3.zip", data="{}"),
                      f"{tmp / 'sb3.zip'} is not an sb3_cacc model (an SB3 model without sb3_cacc metadata)"),
        "foreign": (write_zip(tmp / "other.zip", hello__txt="hi"),
                    f"{tmp / 'other.zip'} is not an sb3_cacc model (no {METADATA_NAME})"),
        "bad JSON": (write_zip(tmp / "json.zip", **{"sb3_cacc__json": "{not json"}),
                     f"{tmp / 'json.zip'} is not a valid sb3_cacc model zip (corrupt: JSONDecodeError"),
        "too large": (write_zip(tmp / "big.zip", **{"sb3_cacc__json": big}),
                      f"{tmp / 'big.zip'} is not a valid sb3_cacc model zip: {METADATA_NAME} is too large"),
        "other format": (write_zip(tmp / "f2.zip", **{"sb3_cacc__json": meta(fmt=2)}),
                         f"{tmp / 'f2.zip'} is not a valid sb3_cacc model zip: its {METADATA_NAME} has format 2"),
        "other family": (write_zip(tmp / "nc.zip", **{"sb3_cacc__json": meta("ConseNet")}),
                         f"{tmp / 'nc.zip'} is not a valid sb3_cacc model zip: its {METADATA_NAME} has format 1, "
                         "algo 'ConseNet'; expected format 1 and one of MATD3, MADDPG"),
        "no weights": (write_zip(tmp / "now.zip", **{"sb3_cacc__json": meta()}),
                       f"{tmp / 'now.zip'} is not a valid sb3_cacc model zip: missing {WEIGHTS_NAME}"),
    }


def test_each_bad_file_is_one_line(tmp_path: Path) -> None:
    for name, (path, message) in bad_files(tmp_path).items():
        error = FileNotFoundError if name == "missing" else ValueError
        with pytest.raises(error) as info:
            read_entries(path, (WEIGHTS_NAME,), algos=class_names("matd3"))
        text = str(info.value)
        assert text.startswith(message) and "\n" not in text, (name, text)


def test_every_family_reads_through_it_with_its_own_classes(tmp_path: Path) -> None:
    matd3_zip = write_zip(tmp_path / "m.zip", **{"sb3_cacc__json": meta("MATD3"), "policy__pth": b"x"})
    with pytest.raises(ValueError, match="expected format 1 and one of IA2C, ConseNet, NeurComm"):
        load_nc_model(matd3_zip)
    nc_zip = write_zip(tmp_path / "n.zip", **{"sb3_cacc__json": meta("NeurComm"), "policy__pth": b"x"})
    with pytest.raises(ValueError, match="expected format 1 and one of MATD3, MADDPG"):
        safe_load(nc_zip)
    assert model_io.read_metadata(nc_zip)["algo"] == "NeurComm"  # the CLI's reader allows every learner
    with pytest.raises(ValueError, match="n.zip cannot be rebuilt"):  # the A2C family's loader, one line
        model_io.load_saved(nc_zip)
    no_env = write_zip(tmp_path / "e.zip", **{"sb3_cacc__json": json.dumps({"format": 1, "algo": "PPO"})})
    with pytest.raises(ValueError, match="names no env"):
        model_io.read_metadata(no_env)


def test_no_module_imports_another_modules_private_names() -> None:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("sb3_cacc")):
                private = [a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")]
                if private:
                    found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: {', '.join(private)}")
    assert not found, "\n".join(found)


# -- the one writer ----------------------------------------------------------------------------

def test_the_writer_writes_metadata_then_entries_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    import torch as th

    state = {"w": th.arange(3.0)}
    data = {"format": FORMAT, "algo": "IA2C", "env_config": {"n_vehicles": 2}}
    model_zip.write_model_zip(tmp_path / "sub" / "m", data, {WEIGHTS_NAME: model_zip.save_tensors(state)})
    path = tmp_path / "sub" / "m.zip"  # ".zip" added, the folder made, as SB3's save
    with zipfile.ZipFile(path) as zf:
        assert [(i.filename, i.compress_type) for i in zf.infolist()] == [
            (METADATA_NAME, zipfile.ZIP_DEFLATED), (WEIGHTS_NAME, zipfile.ZIP_DEFLATED)]
        assert zf.read(METADATA_NAME).decode() == json.dumps(data, indent=2)
    read = read_entries(path, (WEIGHTS_NAME,), algos=("IA2C",))
    assert th.equal(model_zip.load_tensors(read.files[WEIGHTS_NAME], read.label)["w"], state["w"])
    stream = io.BytesIO()  # a stream: written in place, the same entries
    model_zip.write_model_zip(stream, data, {WEIGHTS_NAME: model_zip.save_tensors(state)})
    with zipfile.ZipFile(stream) as zf, zipfile.ZipFile(path) as on_disk:
        assert {n: zf.read(n) for n in zf.namelist()} == {n: on_disk.read(n) for n in on_disk.namelist()}
    before = path.read_bytes()
    with pytest.raises(ValueError):  # NaN in the JSON: refused before the file is touched
        model_zip.write_model_zip(path, dict(data, x=float("nan")), {})
    with pytest.raises(ValueError, match="written from metadata"):
        model_zip.write_model_zip(path, data, {METADATA_NAME: b"{}"})

    def killed(self: zipfile.ZipFile, name: str, payload: bytes) -> None:  # a save that dies halfway
        raise OSError("disk full")

    monkeypatch.setattr(zipfile.ZipFile, "writestr", killed)
    with pytest.raises(OSError, match="disk full"):
        model_zip.write_model_zip(path, data, {WEIGHTS_NAME: b"x"})
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(p.name for p in path.parent.iterdir()) == ["m.zip"]  # no temporary


def test_the_a2c_family_saves_through_the_writer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from sb3_cacc.nc import algo
    from sb3_cacc.nc.algo import IA2C
    from sb3_cacc.envs import make_vec_env

    env = make_vec_env(n_platoons=1, seed=0, n_vehicles=2, delay_aware=False)
    model = IA2C(env, action_type="continuous", n_fc=8, n_lstm=8)
    calls = []
    monkeypatch.setattr(algo, "write_model_zip", lambda path, meta, entries: calls.append((path, list(entries))))
    model.save(tmp_path / "m.zip")
    assert calls == [(tmp_path / "m.zip", [WEIGHTS_NAME, algo.OPTIMIZER_NAME])]
