"""The recorded-data manifest and fetch command, offline: checksums, the zip members, the cache
fallback, and the CI switch that turns a missing-data skip into a failure."""

import hashlib
import io
import zipfile

import pytest

from experiments import data


def test_checksum_good_and_bad(tmp_path):
    f = tmp_path / "x.txt"
    f.write_bytes(b"recorded data\n")
    good = hashlib.sha256(b"recorded data\n").hexdigest()
    assert data.sha256(f) == good
    assert data.verify(f, good) and data.verify(f, good.upper())
    bad = hashlib.sha256(b"recorded data!\n").hexdigest()
    assert not data.verify(f, bad)
    assert not data.verify(tmp_path / "absent.txt", good)


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, blob in members.items():
            z.writestr(name, blob)
    return buf.getvalue()


def test_fetch_checks_every_file_and_writes_only_good_ones(tmp_path):
    plain, inner = b"t\n0.0\n", b"t,x\n0,1\n"
    archive = _zip({"set/inner.csv": inner, "__MACOSX/set/._inner.csv": b"junk"})
    served = {"https://x/plain.txt": plain, "https://x/a.zip": archive}
    calls = []

    def download(url):
        calls.append(url)
        return served[url]

    sha = lambda b: hashlib.sha256(b).hexdigest()  # noqa: E731
    manifest = (
        data.DataFile("d/plain.txt", "https://x/plain.txt", sha(plain)),
        data.DataFile("h/inner.csv", "https://x/a.zip", sha(inner), member="inner.csv"),
    )
    assert data.fetch(tmp_path, manifest, download) == tmp_path
    assert (tmp_path / "d/plain.txt").read_bytes() == plain
    assert (tmp_path / "h/inner.csv").read_bytes() == inner
    # a second fetch finds both files correct and downloads nothing
    calls.clear()
    data.fetch(tmp_path, manifest, download)
    assert calls == []
    # a wrong pinned digest: RuntimeError naming the file, nothing written
    wrong = (data.DataFile("d/other.txt", "https://x/plain.txt", sha(b"something else")),)
    with pytest.raises(RuntimeError, match="d/other.txt"):
        data.fetch(tmp_path, wrong, download)
    assert not (tmp_path / "d/other.txt").exists()


def test_manifest_digests_match_the_shared_files_when_present():
    if not data.SHARED.is_dir():
        pytest.skip(f"{data.SHARED} is absent")
    for entry in data.MANIFEST:
        assert data.verify(data.SHARED / entry.name, entry.sha256), entry.name


def test_cache_is_used_without_shared(tmp_path, monkeypatch):
    monkeypatch.setattr(data, "SHARED", tmp_path / "no_shared")
    monkeypatch.setenv("ROBOCAL_DATA", str(tmp_path / "cache"))
    assert data.root() is None  # an empty cache is not a data folder
    for entry in data.MANIFEST:
        (tmp_path / "cache" / entry.name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "cache" / entry.name).write_bytes(b"")
    assert data.root() == tmp_path / "cache"


def test_missing_data_skips_or_fails_under_the_ci_switch(tmp_path, monkeypatch):
    from conftest import DataPath, missing_data

    monkeypatch.delenv(data.REQUIRE_ENV, raising=False)
    with pytest.raises(pytest.skip.Exception):
        missing_data("no data here")
    with pytest.raises(pytest.skip.Exception):
        DataPath(tmp_path) / "robots"  # a file the data folder lacks
    monkeypatch.setenv(data.REQUIRE_ENV, "1")
    with pytest.raises(pytest.fail.Exception, match="no data here"):
        missing_data("no data here")
    with pytest.raises(pytest.fail.Exception):
        DataPath(tmp_path) / "robots"
    with pytest.raises(RuntimeError, match=data.REQUIRE_ENV):
        monkeypatch.setattr(data, "root", lambda: None)
        data.require_data("the notebook")
