"""A disk cache of generated worlds (:func:`sim.world.make_world`), so that a flight does
not spend seconds of CPU regenerating a ground texture an earlier flight already made.

Generating the default 4096 x 4096 ground and its mip pyramid costs 2 to 3.5 CPU-s (indoor,
outdoor) in every sim process; a sweep or an ablation flies the same (world, seed) many
times. The cache stores each world's pyramids (uncompressed ``.npz``, about 22 MB for the
default size) under a key that names everything the texture depends on: the
:class:`~sim.world.WorldConfig` (its ``repr``, which spells every field exactly), the source
of :mod:`sim.world`, and the versions of numpy, OpenCV and scikit-image (their random
streams and filters make the texels). A cached world is therefore the generated one bit for
bit; a change to any of these makes a new key, and the old file ages out.

Where: ``$MONOFLIGHT_CACHE_DIR/worlds``, else ``$XDG_CACHE_HOME/monoflight/worlds``, else
``~/.cache/monoflight/worlds``. ``MONOFLIGHT_WORLD_CACHE=0`` turns the cache off. The
directory is kept under ``MONOFLIGHT_WORLD_CACHE_MB`` (default 2048 MB) by removing the
least recently used files after each store. Writes go to a temporary file first and are
renamed into place, so concurrent flights (a sweep's lanes) never see half a file; a file
that cannot be read is generated again and replaced. Any I/O failure (read-only home, full
disk) falls back to generating, with a warning: the cache never stops a flight.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from sim import world as world_mod
from sim.world import World, WorldConfig, make_world

log = logging.getLogger(__name__)

#: the environment variables that steer the cache
ENV_DIR = "MONOFLIGHT_CACHE_DIR"
ENV_ENABLE = "MONOFLIGHT_WORLD_CACHE"
ENV_LIMIT_MB = "MONOFLIGHT_WORLD_CACHE_MB"
DEFAULT_LIMIT_MB = 2048.0
#: bump when the file layout changes
FORMAT = 1


def cache_dir(environ: Mapping[str, str] | None = None) -> Path:
    """The directory of the cached worlds (see the module docstring for the order)."""
    env = os.environ if environ is None else environ
    if env.get(ENV_DIR):
        return Path(env[ENV_DIR]) / "worlds"
    base = Path(env["XDG_CACHE_HOME"]) if env.get("XDG_CACHE_HOME") else (
        Path.home() / ".cache")
    return base / "monoflight" / "worlds"


def enabled(environ: Mapping[str, str] | None = None) -> bool:
    """False when ``MONOFLIGHT_WORLD_CACHE`` is ``0``, ``false``, ``no`` or ``off``."""
    env = os.environ if environ is None else environ
    return env.get(ENV_ENABLE, "1").strip().lower() not in ("0", "false", "no", "off")


def limit_bytes(environ: Mapping[str, str] | None = None) -> int:
    """The size the directory is kept under [bytes]; ``ValueError`` naming the variable if
    it is not a non-negative number of MB."""
    env = os.environ if environ is None else environ
    raw = env.get(ENV_LIMIT_MB)
    if raw is None or raw == "":
        return int(DEFAULT_LIMIT_MB * 2**20)
    try:
        mb = float(raw)
    except ValueError:
        raise ValueError(f"{ENV_LIMIT_MB}: {raw!r} is not a number of MB") from None
    if not mb >= 0.0:
        raise ValueError(f"{ENV_LIMIT_MB}: {raw!r} must be >= 0")
    return int(mb * 2**20)


def _versions(config: WorldConfig) -> str:
    from importlib.metadata import PackageNotFoundError, version

    parts = [f"numpy {np.__version__}"]
    names = ["opencv-python-headless"]
    if config.texture != "procedural":
        names.append("scikit-image")
    for name in names:
        try:
            parts.append(f"{name} {version(name)}")
        except PackageNotFoundError:  # installed from elsewhere (a distribution's build)
            import cv2

            parts.append(f"{name} ? (cv2 {getattr(cv2, '__version__', '?')})")
    return "; ".join(parts)


def cache_key(config: WorldConfig) -> str:
    """The hex key of ``config``'s world: its repr, :mod:`sim.world`'s source, the library
    versions and the file format (see the module docstring)."""
    h = hashlib.sha256()
    h.update(f"format {FORMAT}\n{config!r}\n{_versions(config)}\n".encode())
    h.update(Path(world_mod.__file__).read_bytes())
    return h.hexdigest()[:32]


def _arrays(world: World) -> dict[str, np.ndarray]:
    out = {f"g{i}": lv for i, lv in enumerate(world.levels)}
    for j, levels in enumerate(world.object_levels):
        out.update({f"o{j}_{i}": lv for i, lv in enumerate(levels)})
    return out


def _pyramid(arrays: Mapping[str, np.ndarray], prefix: str) -> tuple[np.ndarray, ...]:
    levels = []
    i = 0
    while f"{prefix}{i}" in arrays:
        lv = np.ascontiguousarray(arrays[f"{prefix}{i}"])
        lv.setflags(write=False)
        levels.append(lv)
        i += 1
    return tuple(levels)


def _load(path: Path, config: WorldConfig) -> World:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    ground = _pyramid(arrays, "g")
    objects = tuple(_pyramid(arrays, f"o{j}_") for j in range(len(config.objects)))
    n = config.size_texels
    if (not ground or ground[0].shape != (n, n) or ground[0].dtype != np.uint8
            or any(not lv for lv in objects)):
        raise ValueError(f"{path.name}: not the pyramids of this world")
    return World(config=config, levels=ground, object_levels=objects)


def _store(path: Path, world: World) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **_arrays(world))  # type: ignore[arg-type]
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def prune(directory: Path, keep_bytes: int, keep: Path | None = None) -> list[Path]:
    """Remove the least recently used ``*.npz`` in ``directory`` until the rest fit in
    ``keep_bytes`` (``keep``, the file just stored, stays). Returns the removed files."""
    files = []
    for p in directory.glob("*.npz"):
        try:
            st = p.stat()
        except OSError:
            continue
        files.append((st.st_mtime, st.st_size, p))  # a hit touches its file
    files.sort()
    total = sum(size for _, size, _ in files)
    removed = []
    for _, size, p in files:
        if total <= keep_bytes:
            break
        if keep is not None and p == keep:
            continue
        try:
            p.unlink()
        except OSError:
            continue
        total -= size
        removed.append(p)
    return removed


def load_or_make_world(config: WorldConfig, environ: Mapping[str, str] | None = None
                       ) -> World:
    """``make_world(config)``, taken from the disk cache when an earlier process made it
    (bit for bit the same world), and stored there otherwise."""
    if not enabled(environ):
        return make_world(config)
    directory = cache_dir(environ)
    path = directory / f"{config.kind}-{cache_key(config)}.npz"
    if path.is_file():
        try:
            world = _load(path, config)
            os.utime(path)  # most recently used
            return world
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            log.warning("world cache: %s unreadable (%s); generating it again", path, e)
    world = make_world(config)
    try:
        keep_bytes = limit_bytes(environ)
    except ValueError as e:
        log.warning("world cache: %s; keeping it under the default %.0f MB", e,
                    DEFAULT_LIMIT_MB)
        keep_bytes = int(DEFAULT_LIMIT_MB * 2**20)
    try:
        _store(path, world)
        prune(directory, keep_bytes, keep=path)
    except OSError as e:
        log.warning("world cache: could not store %s (%s); the flight goes on without it",
                    path, e)
    return world
