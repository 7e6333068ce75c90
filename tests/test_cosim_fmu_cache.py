"""The cache of unpacked FMUs (cosim/running_fmu.py): keyed by content, filled atomically by any
number of processes at once, never one library loaded twice at the same time in one process."""

from __future__ import annotations

import multiprocessing
import shutil

import pytest

from cosim_testfmus import test_fmus  # noqa: F401 - fixture
from fmpy import read_model_description

import hamr_cosim.cosim.running_fmu as running_fmu
from hamr_cosim.cosim.running_fmu import CoSim2, unpacked


def _isolated(tmp_path, monkeypatch):
    monkeypatch.setattr(running_fmu, "FMU_CACHE", tmp_path / "cache")
    return tmp_path / "cache"


def test_an_fmu_is_unpacked_once_per_content(test_fmus, tmp_path, monkeypatch):
    cache = _isolated(tmp_path, monkeypatch)
    fmu = tmp_path / "c.fmu"
    shutil.copy(test_fmus["circuit"], fmu)
    first = unpacked(fmu)
    assert (first / "modelDescription.xml").is_file() and first.parent == cache
    assert unpacked(fmu) == first
    shutil.copy(test_fmus["controller"], fmu)  # the same path, another FMU: another entry
    other = unpacked(fmu)
    assert other != first and (other / "modelDescription.xml").read_bytes() != (first / "modelDescription.xml").read_bytes()
    assert sorted(p.name for p in cache.iterdir()) == sorted([first.name, other.name])  # no temporary folders left


def _unpack(args):
    cache, fmu = args
    running_fmu.FMU_CACHE = cache
    return str(unpacked(fmu))


def test_processes_that_unpack_at_once_share_one_complete_entry(test_fmus, tmp_path, monkeypatch):
    cache = _isolated(tmp_path, monkeypatch)
    with multiprocessing.get_context("fork").Pool(4) as pool:
        got = pool.map(_unpack, [(cache, test_fmus["mechanics"])] * 8)
    assert len(set(got)) == 1
    entries = list(cache.iterdir())
    assert [e.name for e in entries] == [got[0].rsplit("/", 1)[1]]
    files = sorted(p.relative_to(entries[0]).as_posix() for p in entries[0].rglob("*") if p.is_file())
    assert "modelDescription.xml" in files and any(f.startswith("binaries/") for f in files)


def test_two_open_instances_of_one_fmu_do_not_share_its_library(test_fmus, tmp_path, monkeypatch):
    _isolated(tmp_path, monkeypatch)
    path = test_fmus["circuit"]
    md = read_model_description(str(path))
    work = tmp_path / "work"
    a = CoSim2(path, md, "a", work)
    b = CoSim2(path, md, "b", work)
    try:
        assert a.shared and not b.shared
        assert b.unzipdir == work / "b" and a.unzipdir != b.unzipdir
    finally:
        a.close()
        b.close()
    assert a.unzipdir.is_dir() and not b.unzipdir.exists()  # the cache's entry stays, the private copy goes
    c = CoSim2(path, md, "c", work)
    assert c.shared and c.unzipdir == a.unzipdir
    c.close()


def test_the_cache_keeps_the_recently_used_entries_only(test_fmus, tmp_path, monkeypatch):
    import os
    import time

    cache = _isolated(tmp_path, monkeypatch)
    monkeypatch.setattr(running_fmu, "CACHE_ENTRIES", 2)
    now = time.time()
    for i, age_h in enumerate((0.5, 2, 3, 24 * 8)):  # hours since last use
        entry = cache / f"old{i}"
        entry.mkdir(parents=True)
        os.utime(entry, (now - age_h * 3600, now - age_h * 3600))
    fresh = unpacked(test_fmus["circuit"])
    # kept: the new one and the one used half an hour ago (within the hour, whatever the count);
    # gone: beyond the 2 most recent and unused for over an hour, and the one unused for 8 days
    assert sorted(p.name for p in cache.iterdir()) == sorted([fresh.name, "old0"])


def _fmpy_functions(fmpy_object) -> dict:
    """Each loaded fmi* function: its address in the object's library and its prototype."""
    import ctypes

    return {name: (ctypes.cast(f, ctypes.c_void_p).value, f.argnames, list(f.argtypes or []), f.restype)
            for name, f in fmpy_object._functions.items()}


@pytest.mark.parametrize("fmi, interface, classname", [(2, "cs", "FMU2Slave"), (3, "cs", "FMU3Slave"),
                                                       (2, "me", "FMU2Model"), (3, "me", "FMU3Model")])
def test_cached_prototypes_load_what_fmpy_loads_from_each_fmus_own_library(built_fmus, built_fmus3, built_me, fmi,
                                                                          interface, classname, monkeypatch):
    """The prototype table is made with the class, from no FMU, and serves every FMU with that
    FMU's own functions: the same names, addresses and types as fmpy's own loading gives."""
    import fmpy.fmi2
    import fmpy.fmi3

    paths = (built_me[fmi] if interface == "me" else built_fmus if fmi == 2 else built_fmus3)
    monkeypatch.setattr(running_fmu, "_FMPY_CLASSES", {})  # the class made afresh, before any FMU is loaded
    cls = running_fmu.fmpy_class(classname)
    assert len(cls.prototypes) > 30
    fmpy_base = getattr(fmpy.fmi2 if fmi == 2 else fmpy.fmi3, classname)
    loaded = {}
    for name in (("piezo_lumped", "piezo_nonlinear") if interface == "me" else ("mocap", "encoder")):
        md = read_model_description(str(paths[name]))
        token = md.guid if fmi == 2 else md.instantiationToken
        identifier = (md.modelExchange if interface == "me" else md.coSimulation).modelIdentifier
        unzipdir = str(unpacked(paths[name]))
        cached, own = (_fmpy_functions(c(guid=token, unzipDirectory=unzipdir, modelIdentifier=identifier, instanceName="x"))
                       for c in (cls, fmpy_base))
        assert cached == own and len(own) > 30
        loaded[name] = cached
    first, second = loaded.values()
    assert any(v[0] != first[k][0] for k, v in second.items())  # each FMU's own library


def test_an_fmu_file_is_hashed_once_until_it_changes(test_fmus, tmp_path, monkeypatch):
    """The unpacked folder is found by the file's digest, kept by the file's identity on disk: a
    rewritten file (another modification time) is hashed again and finds its own entry."""
    import os

    _isolated(tmp_path, monkeypatch)
    hashed = []
    real = running_fmu.hashlib.sha256
    monkeypatch.setattr(running_fmu.hashlib, "sha256", lambda data: hashed.append(len(data)) or real(data))
    fmu = tmp_path / "x.fmu"
    shutil.copy(test_fmus["circuit"], fmu)
    first = unpacked(fmu)
    assert unpacked(fmu) == first and len(hashed) == 1
    shutil.copy(test_fmus["controller"], fmu)
    st = os.stat(fmu)
    os.utime(fmu, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # a rewrite within the clock's tick, too
    other = unpacked(fmu)
    assert other != first and len(hashed) == 2
    assert (other / "modelDescription.xml").read_bytes() == read_zip_member(test_fmus["controller"], "modelDescription.xml")


def read_zip_member(path, name: str) -> bytes:
    import zipfile

    with zipfile.ZipFile(path) as z:
        return z.read(name)
