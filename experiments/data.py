"""The recorded data of the tests, validation scripts and notebooks: where it is, how to get it.

Real recordings by other groups stay outside the repository. They are read from
``../shared/data`` next to the clone when present, else from a cache folder (``$ROBOCAL_DATA``,
default ``~/.cache/robocal/data``) that this command fills from the public upstreams, each file
at a pinned commit and checked against its SHA-256::

    python -m experiments.data fetch [--dest DIR]   # download what is missing, check every file
    python -m experiments.data status                # where each file is found, checked or not
    python -m experiments.data path                  # the folder the tests will read

The two URDFs of ``../shared/data/robots`` were derived by hand from their upstreams (no file
there matches them byte for byte), so they are not fetched: tests that need a robot use the
shipped models (``dynid.models``) and dynid's own URDF export.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import os
import sys
import tempfile
import urllib.request
import zipfile
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "DataFile",
    "MANIFEST",
    "SHARED",
    "cache_dir",
    "root",
    "sha256",
    "verify",
    "fetch",
    "require_data",
]

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@dataclass(frozen=True)
class DataFile:
    """One recorded file: its place under the data folder, where it comes from, its digest.

    ``url`` is a file at a pinned commit; with ``member``, a zip archive at a pinned commit and
    the name of the file inside it (matched on the last path component).
    """

    name: str
    url: str
    sha256: str
    member: str | None = None


_PANDA = (
    "https://raw.githubusercontent.com/marcocognetti/FrankaEmikaPandaDynModel/"
    "24d85ce4e648e2e894c832bfeee9b16711eb1a1a/matlab/data/Exciting_Traj/Trajectory_1/"
)
_ETHZ = (
    "https://github.com/ethz-asl/hand_eye_calibration/raw/"
    "966cd92518f24aa7dfdacc8ba9c5fa4a441270cd/datasets/"
)
_GAZ = "dynid/panda_gaz_trajectory1/"

# The upstream of each file (licences in ../shared/data/README.md: the Panda log GPL-3.0, the
# ethz data BSD-3-Clause); the digests are those of the files in ../shared/data.
MANIFEST: tuple[DataFile, ...] = (
    DataFile(
        _GAZ + "measured_time.txt",
        _PANDA + "rbt_log/exciting_traj_time.txt",
        "031063612f297011dc005ab29830903e36f4bfeba77bce59c0fbde13620fb20d",
    ),
    DataFile(
        _GAZ + "measured_positions.txt",
        _PANDA + "rbt_log/exciting_traj_positions.txt",
        "50bf82a082c439aff8220e8142985c8dd783f7ddc1415987cd75c9efb88bcf69",
    ),
    DataFile(
        _GAZ + "measured_velocity.txt",
        _PANDA + "rbt_log/exciting_traj_velocity.txt",
        "3340f299e926c501b66d540fa461ea0a7184b8dda32e505ebed062db57860d49",
    ),
    DataFile(
        _GAZ + "measured_torques.txt",
        _PANDA + "rbt_log/exciting_traj_torques.txt",
        "11fda32785bb29ce444e14e0f45f4893aab7142dc6ee29576d828ab154852f9c",
    ),
    DataFile(
        _GAZ + "gen_params.txt",
        _PANDA + "gen_params.txt",
        "4be752cef1d78c38b45199cdc36ed2ce50866139760fcd3f1a6cb8a2d7d848e7",
    ),
    DataFile(
        _GAZ + "gen_q0.txt",
        _PANDA + "gen_q0.txt",
        "cb7933dfe2457cdf2ac2be6e122274656557203c69c0d16dcffa9f79c8df663c",
    ),
    DataFile(
        "handeye/ethz_robot_arm_real/hand_base_link_sr300_hinge.csv",
        _ETHZ + "robot_arm_w_color_camera_real.zip",
        "3ca5f8d9858c0310a659f9c9a560509c75d2e0c0606bcef320e2f1700c9cc35c",
        member="hand_base_link_sr300_hinge.csv",
    ),
    DataFile(
        "handeye/ethz_robot_arm_real/eye_target_ir.csv",
        _ETHZ + "robot_arm_w_color_camera_real.zip",
        "7b5abe41d3b95b20a1abc081fc91de7181db257f9bf8777413f5ca07514cbd7d",
        member="eye_target_ir.csv",
    ),
    DataFile(
        "handeye/ethz_robot_arm_sim/hand.csv",
        _ETHZ + "robot_arm_w_color_camera_sim.zip",
        "99ca5a9170281559f272b0d61a30ea5a61f81397663a2f2a4cd2997440e1d347",
        member="hand.csv",
    ),
    DataFile(
        "handeye/ethz_robot_arm_sim/eye.csv",
        _ETHZ + "robot_arm_w_color_camera_sim.zip",
        "251ca076fb5f0584683d9cdd1038182ea277498deca70a1047f0b4cd2334cf03",
        member="eye.csv",
    ),
)

# set (to 1) by CI: a test, validation script or notebook that lacks the data fails, not skips
REQUIRE_ENV = "ROBOCAL_REQUIRE_DATA"


def cache_dir() -> Path:
    """``$ROBOCAL_DATA``, else ``~/.cache/robocal/data``."""
    env = os.environ.get("ROBOCAL_DATA")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "robocal" / "data"


def root() -> Path | None:
    """The data folder to read: ``../shared/data`` when present, else the cache when it holds
    every file of :data:`MANIFEST` (not re-hashed here: :func:`fetch` checked them), else None."""
    if SHARED.is_dir():
        return SHARED
    cache = cache_dir()
    if all((cache / f.name).is_file() for f in MANIFEST):
        return cache
    return None


def required() -> bool:
    """True when the environment asks for the data (``ROBOCAL_REQUIRE_DATA=1``, as in CI)."""
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def require_data(what: str = "this check", *needed: str) -> Path | None:
    """The data folder (:func:`root`; with ``needed``, the first of ``../shared/data`` and the
    cache that holds each of those relative paths); where there is none, a message (``None``
    returned) or, when the data is required (:func:`required`), ``RuntimeError``. For scripts
    and notebooks."""
    if not needed:
        r = root()
        if r is not None:
            return r
    else:
        for r in (SHARED, cache_dir()):
            if all((r / n).exists() for n in needed):
                return r
    msg = (
        f"{what} needs the recorded data ({', '.join(needed) or 'every file'}): neither "
        f"{SHARED} nor the cache {cache_dir()} holds it (`python -m experiments.data fetch` "
        "fills the cache; the robots/ URDFs exist only in ../shared/data)"
    )
    if required():
        raise RuntimeError(msg + f"; {REQUIRE_ENV} is set, so this is an error")
    print(msg + ": skipped")
    return None


def sha256(path: str | Path, block: int = 1 << 20) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def verify(path: str | Path, expected: str) -> bool:
    """True when the file exists and its SHA-256 is ``expected`` (hex, any case)."""
    path = Path(path)
    return path.is_file() and sha256(path) == expected.strip().lower()


def _download(url: str) -> bytes:
    req = urllib.request.Request(url, headers={"User-Agent": "robocal-data-fetch"})
    with urllib.request.urlopen(req, timeout=120) as r:
        return r.read()


def _member(archive: bytes, name: str, url: str) -> bytes:
    with zipfile.ZipFile(io.BytesIO(archive)) as z:
        hits = [n for n in z.namelist() if n.rsplit("/", 1)[-1] == name and "__MACOSX" not in n]
        if len(hits) != 1:
            raise RuntimeError(f"{url}: expected one {name!r} in the archive, found {hits}")
        return z.read(hits[0])


def _place(data: bytes, entry: DataFile, dest: Path) -> None:
    """Write ``data`` to ``dest / entry.name`` if its digest is the manifest's (atomically)."""
    digest = hashlib.sha256(data).hexdigest()
    if digest != entry.sha256:
        raise RuntimeError(
            f"{entry.name}: SHA-256 {digest} from {entry.url} is not the pinned "
            f"{entry.sha256}; nothing written"
        )
    target = dest / entry.name
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=target.parent, delete=False) as tmp:
        tmp.write(data)
    os.replace(tmp.name, target)


def fetch(dest: str | Path | None = None, manifest=MANIFEST, download=_download) -> Path:
    """Download every file of ``manifest`` missing or wrong in ``dest`` (default
    :func:`cache_dir`), check each digest, and return ``dest``. A file whose digest differs is
    never written (``RuntimeError`` at the end naming every failure)."""
    dest = Path(dest) if dest is not None else cache_dir()
    archives: dict[str, bytes] = {}
    failures = []
    for entry in manifest:
        if verify(dest / entry.name, entry.sha256):
            print(f"ok       {entry.name}")
            continue
        try:
            if entry.member is None:
                data = download(entry.url)
            else:
                if entry.url not in archives:
                    archives[entry.url] = download(entry.url)
                data = _member(archives[entry.url], entry.member, entry.url)
            _place(data, entry, dest)
            print(f"fetched  {entry.name}")
        except Exception as e:  # report every file, then fail
            failures.append(f"{entry.name}: {e}")
            print(f"FAILED   {entry.name}: {e}", file=sys.stderr)
    if failures:
        raise RuntimeError(f"{len(failures)} file(s) not fetched:\n" + "\n".join(failures))
    return dest


def status() -> int:
    """Print where each file is found and whether its digest is the pinned one; 0 when every
    file is there and correct in the folder :func:`root` picks."""
    r = root()
    print(f"shared folder {SHARED}: {'present' if SHARED.is_dir() else 'absent'}")
    print(f"cache folder  {cache_dir()}")
    print(f"tests read    {r if r is not None else 'nothing (data tests skip)'}")
    bad = 0
    for entry in MANIFEST:
        ok = r is not None and verify(r / entry.name, entry.sha256)
        bad += not ok
        print(f"{'ok ' if ok else 'BAD'}  {entry.name}")
    return 1 if bad else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m experiments.data", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fetch", help="download the missing files into the cache, check each")
    f.add_argument("--dest", help="folder to fill (default $ROBOCAL_DATA or ~/.cache/robocal/data)")
    sub.add_parser("status", help="where each file is found, and whether it checks")
    sub.add_parser("path", help="print the folder the tests read")
    args = p.parse_args(argv)
    if args.command == "fetch":
        try:
            print(f"data in {fetch(args.dest)}")
        except (RuntimeError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
        return 0
    if args.command == "status":
        return status()
    r = root()
    if r is None:
        print("no data folder (run `python -m experiments.data fetch`)", file=sys.stderr)
        return 1
    print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
