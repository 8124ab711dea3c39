"""The atomic generation store: a plan folder's outputs written all or nothing, kill -9 included.

:func:`write_outputs` builds every file in a new generation folder inside ``DIR/.formation4d/`` and switches to it
with one atomic rename; a manifest records what formation4d wrote, and only that is ever replaced or deleted.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
import time
import uuid
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows: no lock
    fcntl = None

from .. import __version__
from ..errors import InputError

__all__ = ["PLAN_OUTPUTS", "STORE", "MANIFEST", "read_manifest", "check_out_dir", "write_outputs", "current_generation"]


PLAN_OUTPUTS = (
    "trajectories.csv",
    "segments.csv",
    "plan.json",
    "waypoints",
    "figures",
    "view.html",
    "export",
    "trajectories.unsafe.csv",
    "plan.unsafe.json",
)
"""Every name a plan folder can hold; writing a new plan drops the old plan's entries among them (only those
formation4d wrote, by its manifest), so nothing derived from an older plan (figures, exports, waypoint tables of
UAVs that no longer exist) survives beside it."""

STORE = ".formation4d"
"""The hidden folder inside a plan folder where formation4d keeps its generations (``gen-*``) and the
``current`` link."""
MANIFEST = ".formation4d-manifest.json"
"""What formation4d wrote into a folder: every top-level name and every file with its size and SHA-256."""
_LINK_PREFIX = ".formation4d-link-"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive advisory lock (``fcntl.flock``) held for the block: concurrent writers into one folder take
    turns; a killed holder's lock goes with its process."""
    f = open(path, "a+")
    try:
        if fcntl is not None:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        yield
    finally:
        f.close()  # releases the lock


def read_manifest(out_dir) -> dict | None:
    """The manifest of the plan folder ``out_dir`` (``None`` when formation4d has not written there, or the
    manifest is unreadable: then nothing in the folder counts as formation4d's)."""
    path = Path(out_dir) / STORE / "current" / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not (
        isinstance(doc, dict)
        and isinstance(doc.get("names"), list)
        and all(isinstance(n, str) and n and "/" not in n and n not in (".", "..", STORE) for n in doc["names"])
    ):
        return None
    return doc


def _link_target(name: str) -> str:
    return f"{STORE}/current/{name}"


def _is_our_link(path: Path, name: str) -> bool:
    try:
        return path.is_symlink() and os.readlink(path) == _link_target(name)
    except OSError:
        return False


def _clean_stale(out_dir: Path, store: Path) -> None:
    """Remove what killed runs left behind (called with the lock held, so no live run owns any of it): every
    generation but the current one, half-made links, folders set aside for deletion."""
    keep = {"lock", "current", "previous"}
    for link in ("current", "previous"):
        with contextlib.suppress(OSError):
            keep.add(os.readlink(store / link))
    for p in store.iterdir():
        if p.name in keep:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            with contextlib.suppress(OSError):
                p.unlink()
    names = set((read_manifest(out_dir) or {}).get("names", ()))
    for p in out_dir.iterdir():  # links of a generation that never became current
        if p.name not in names and _is_our_link(p, p.name):
            with contextlib.suppress(OSError):
                p.unlink()
    for p in out_dir.glob(_LINK_PREFIX + "*"):
        with contextlib.suppress(OSError):
            p.unlink()
    # staging folders of formation4d <= 0.1 (beside the destination), unless a run might still be using them
    for p in out_dir.resolve().parent.glob(".formation4d-*"):
        with contextlib.suppress(OSError):
            if p.is_dir() and time.time() - p.stat().st_mtime > 600:
                shutil.rmtree(p, ignore_errors=True)


def _carry(src: Path, dst: Path) -> None:
    """Bring ``src`` (a file or folder of the current generation) into the new one: hard links (files are never
    changed in place, so sharing them is safe), a copy where links are not possible."""

    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    if src.is_dir():
        shutil.copytree(src, dst, copy_function=link, symlinks=True)
    else:
        link(src, dst)


def _point(out_dir: Path, store: Path, name: str) -> None:
    """Make ``out_dir/name`` the link ``.formation4d/current/name`` (atomically over whatever was there; a real
    folder in the way is first set aside inside the store and removed once the new plan is in place)."""
    path = out_dir / name
    if _is_our_link(path, name):
        return
    tmp = out_dir / f"{_LINK_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    os.symlink(_link_target(name), tmp)
    try:
        os.replace(tmp, path)
    except OSError:
        if not (path.is_dir() and not path.is_symlink()):
            raise
        os.replace(path, store / f"replaced-{uuid.uuid4().hex[:8]}")
        os.replace(tmp, path)


def check_out_dir(out_dir) -> Path:
    """Refuse (exit 2, before any work) an output folder that is an existing file, or that cannot be created or
    written."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder (expected an output folder)")
    probe = out_dir
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise InputError(f"{out_dir}: cannot create the output folder ({probe} is a file)")
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        raise InputError(f"{out_dir}: cannot write there ({probe}: permission denied)")
    return out_dir


def write_outputs(
    out_dir, files: dict, writers=(), remove=(), expect: str | None = None, merge=(), drop=()
) -> list[Path]:
    """Write ``files`` ({relative path: text or bytes}) and run ``writers`` (callables taking a folder) into
    ``out_dir``, all or nothing, even under ``kill -9``. Returns the paths written.

    Design (docs/file-formats.md, "Output folders"): the new content is written into a fresh generation folder
    ``out_dir/.formation4d/gen-*``; every top-level name formation4d writes is a relative link
    ``out_dir/NAME -> .formation4d/current/NAME``; one atomic rename of the link ``.formation4d/current`` then
    switches every name from the old generation to the new one at once. So at every instant the folder shows
    the complete old plan or the complete new one. Entries of the old generation that are not rewritten are
    carried into the new one (hard links), except the names in ``remove`` (``PLAN_OUTPUTS`` for a new plan).
    A manifest (:data:`MANIFEST`) lists what formation4d wrote; nothing else in the folder is ever replaced
    or deleted, except an entry in the way of a name being written. Concurrent writers into one folder are
    serialised by a lock (``.formation4d/lock``); leftovers of killed runs are removed by the next one. With
    ``expect`` (a :func:`current_generation` name read before the work began), nothing is written if another
    run replaced the plan meanwhile (exit 2), so what is added (figures, exports) always belongs to the plan
    beside it.

    ``merge`` names top-level folders (``export``) whose old files are kept file by file: a file rewritten now
    replaces the old one, every other is carried over, except formation4d's own files (by the old manifest)
    under a path prefix in ``drop`` (``export/px4/``: that firmware's missions, all replaced together). Files
    that formation4d did not write (a user's own) are always carried and never listed as formation4d's."""
    out_dir = check_out_dir(out_dir)
    store = out_dir / STORE
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        store.mkdir(exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out_dir}: cannot create the output folder ({exc.strerror or exc})") from None
    try:
        with _locked(store / "lock"):
            return _write_generation(out_dir, store, files, writers, set(remove), expect, set(merge), tuple(drop))
    except PermissionError as exc:
        raise InputError(f"{out_dir}: cannot write there ({exc.strerror or exc})") from None


def current_generation(out_dir) -> str | None:
    """The name of the generation folder the plan folder shows now (``None`` if formation4d has not written
    there). A reader that wants one consistent plan while others may write reads from
    ``out_dir/.formation4d/<that name>/`` (kept until the write after next)."""
    try:
        return os.readlink(Path(out_dir) / STORE / "current")
    except OSError:
        return None


def _merge_old(store: Path, gen: Path, name: str, old: dict, drop: tuple) -> set:
    """Carry the old generation's files under the folder ``name`` that ``gen`` does not rewrite (:func:`write_outputs`
    ``merge``); returns the carried files formation4d did not write (relative paths)."""
    ours = set(old.get("files", {})) if isinstance(old.get("files"), dict) else set()
    base = store / "current"
    foreign = set()
    for src in sorted((base / name).rglob("*")):
        if src.is_dir() and not src.is_symlink():
            continue
        rel = str(src.relative_to(base))
        if (gen / rel).exists() or (rel in ours and rel.startswith(drop)):
            continue
        (gen / rel).parent.mkdir(parents=True, exist_ok=True)
        _carry(src, gen / rel)
        if rel not in ours:
            foreign.add(rel)
    return foreign


def _write_generation(
    out_dir: Path, store: Path, files: dict, writers, remove: set, expect, merge: set = frozenset(), drop: tuple = ()
) -> list[Path]:
    _clean_stale(out_dir, store)
    old = read_manifest(out_dir)
    gen = Path(tempfile.mkdtemp(prefix="gen-", dir=store))
    try:
        os.chmod(gen, 0o755)  # mkdtemp makes it private; a plan folder is as readable as any other
        for rel, content in files.items():
            p = gen / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        for w in writers:
            w(gen)
        written = sorted(out_dir / p.relative_to(gen) for p in gen.rglob("*") if p.is_file())
        tops = {p.name for p in gen.iterdir()}
        if STORE in tops or MANIFEST in tops:
            raise InputError(f"{out_dir}: the names {STORE} and {MANIFEST} are formation4d's own")
        foreign = set()
        if old is not None:
            for name in sorted(merge & tops & set(old["names"])):
                if (store / "current" / name).is_dir():
                    foreign |= _merge_old(store, gen, name, old, drop)
        if old is not None:
            for name in old["names"]:
                src = store / "current" / name
                if name not in tops and name not in remove and name != MANIFEST and (src.exists() or src.is_symlink()):
                    _carry(src, gen / name)
                    tops.add(name)
        entries = {
            str(p.relative_to(gen)): {"bytes": p.stat().st_size, "sha256": _sha256(p)}
            for p in sorted(gen.rglob("*"))
            if p.is_file() and str(p.relative_to(gen)) not in foreign
        }
        manifest = {
            "formation4d_version": __version__,
            "written_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "names": sorted(tops | {MANIFEST}),
            "files": entries,
        }
        (gen / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        for name in sorted(tops | {MANIFEST}):
            _point(out_dir, store, name)
        before = current_generation(out_dir)
        if expect is not None and before != expect:
            raise InputError(f"{out_dir}: the plan was replaced while this command ran; nothing written, run it again")
        link = store / f"current-{uuid.uuid4().hex[:8]}"
        os.symlink(gen.name, link)
        os.replace(link, store / "current")  # the switch: one atomic rename
    except BaseException:
        shutil.rmtree(gen, ignore_errors=True)
        raise
    if before is not None:  # kept until the next write, for readers that resolved it just before the switch
        link = store / f"previous-{uuid.uuid4().hex[:8]}"
        os.symlink(before, link)
        os.replace(link, store / "previous")
    if old is not None:
        for name in old["names"]:
            if name not in tops and name != MANIFEST and _is_our_link(out_dir / name, name):
                with contextlib.suppress(OSError):
                    (out_dir / name).unlink()
    _clean_stale(out_dir, store)
    return written
