"""The disk cache of generated worlds (sim/world_cache.py).

GIVEN a world config, WHEN a process asks for its world twice through the cache, THEN the
second comes from the file and equals the generated one bit for bit; a different config, a
corrupt file, a full limit and a read-only directory each behave as the module says.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from sim import world_cache
from sim.world import PoorRegion, WorldConfig, WorldObject, make_world
from sim.world_cache import cache_dir, cache_key, limit_bytes, load_or_make_world, prune

SMALL = dict(size_texels=256, object_texture_texels=64)


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    return {"MONOFLIGHT_CACHE_DIR": str(tmp_path), **extra}


def _same(a: object, b: object) -> None:
    la, lb = a.levels, b.levels  # type: ignore[attr-defined]
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    oa, ob = a.object_levels, b.object_levels  # type: ignore[attr-defined]
    assert len(oa) == len(ob)
    for px, py in zip(oa, ob, strict=True):
        for x, y in zip(px, py, strict=True):
            assert np.array_equal(x, y)


@pytest.mark.parametrize("cfg", [
    WorldConfig(kind="indoor", seed=3, **SMALL),
    WorldConfig(kind="outdoor", seed=4, **SMALL,
                poor_regions=(PoorRegion("paving", 0.0, 0.5, 0.0, 0.5),)),
    WorldConfig(kind="indoor", seed=5, **SMALL,
                objects=(WorldObject("box", 1.0, 1.0, 0.5, length_m=0.4, width_m=0.3),)),
])
def test_second_load_is_the_generated_world_bit_for_bit(tmp_path: Path,
                                                        cfg: WorldConfig) -> None:
    env = _env(tmp_path)
    first = load_or_make_world(cfg, env)
    files = list(cache_dir(env).glob("*.npz"))
    assert len(files) == 1
    again = load_or_make_world(cfg, env)
    _same(again, make_world(cfg))
    _same(first, again)
    assert again.config == cfg
    assert all(not lv.flags.writeable for lv in again.levels)


def test_cache_hit_does_not_generate(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    env = _env(tmp_path)
    cfg = WorldConfig(kind="indoor", seed=1, **SMALL)
    load_or_make_world(cfg, env)
    calls: list[WorldConfig] = []
    monkeypatch.setattr(world_cache, "make_world", lambda c: calls.append(c) or make_world(c))
    load_or_make_world(cfg, env)
    assert calls == []


@pytest.mark.parametrize("change", [dict(seed=2), dict(kind="outdoor"), dict(texel_m=0.005),
                                    dict(size_texels=512)])
def test_any_field_changes_the_key(change: dict[str, object]) -> None:
    base = WorldConfig(kind="indoor", seed=1, **SMALL)
    other = WorldConfig(**{**dict(kind="indoor", seed=1, **SMALL), **change})  # type: ignore[arg-type]
    assert cache_key(base) != cache_key(other)
    assert cache_key(base) == cache_key(WorldConfig(kind="indoor", seed=1, **SMALL))


def test_corrupt_file_is_generated_again(tmp_path: Path) -> None:
    env = _env(tmp_path)
    cfg = WorldConfig(kind="indoor", seed=7, **SMALL)
    load_or_make_world(cfg, env)
    (path,) = cache_dir(env).glob("*.npz")
    path.write_bytes(b"not a zip file")
    world = load_or_make_world(cfg, env)
    _same(world, make_world(cfg))
    _same(load_or_make_world(cfg, env), world)  # and the file was replaced


def test_off_switch_writes_nothing(tmp_path: Path) -> None:
    env = _env(tmp_path, MONOFLIGHT_WORLD_CACHE="0")
    load_or_make_world(WorldConfig(kind="indoor", seed=1, **SMALL), env)
    assert not cache_dir(env).exists()


def test_limit_removes_least_recently_used(tmp_path: Path) -> None:
    d = tmp_path / "worlds"
    d.mkdir()
    for i, name in enumerate(("old", "mid", "new")):
        p = d / f"{name}.npz"
        p.write_bytes(b"x" * 1000)
        os.utime(p, (1000 + i, 1000 + i))
    removed = prune(d, 2000)
    assert [p.name for p in removed] == ["old.npz"]
    assert sorted(p.name for p in d.glob("*.npz")) == ["mid.npz", "new.npz"]
    assert prune(d, 0, keep=d / "new.npz") == [d / "mid.npz"]
    assert (d / "new.npz").is_file()


def test_zero_limit_keeps_only_the_world_just_stored(tmp_path: Path) -> None:
    env = _env(tmp_path, MONOFLIGHT_WORLD_CACHE_MB="0")
    for seed in (1, 2):
        load_or_make_world(WorldConfig(kind="indoor", seed=seed, **SMALL), env)
    (kept,) = cache_dir(env).glob("*.npz")
    assert cache_key(WorldConfig(kind="indoor", seed=2, **SMALL)) in kept.name


@pytest.mark.parametrize("raw", ["lots", "-1", "nan"])
def test_bad_limit_names_the_variable(raw: str) -> None:
    with pytest.raises(ValueError, match="MONOFLIGHT_WORLD_CACHE_MB"):
        limit_bytes({"MONOFLIGHT_WORLD_CACHE_MB": raw})


def test_bad_limit_does_not_stop_the_flight(tmp_path: Path) -> None:
    env = _env(tmp_path, MONOFLIGHT_WORLD_CACHE_MB="lots")
    cfg = WorldConfig(kind="indoor", seed=1, **SMALL)
    _same(load_or_make_world(cfg, env), make_world(cfg))


def test_unwritable_directory_falls_back_to_generating(tmp_path: Path, monkeypatch) -> None:
    # GIVEN a cache directory the flight may not write into (refused as the kernel refuses
    # a read-only directory: for every user, root included)
    from sim import world_cache

    def refuse(src: object, dst: object) -> None:
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(world_cache.os, "replace", refuse)
    cfg = WorldConfig(kind="indoor", seed=1, **SMALL)
    # WHEN the world is loaded THEN it is generated, the same arrays, and nothing is kept
    _same(load_or_make_world(cfg, {"MONOFLIGHT_CACHE_DIR": str(tmp_path / "c")}),
          make_world(cfg))
    assert not list((tmp_path / "c").rglob("*.npz"))


def test_store_failure_falls_back_to_generating(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache directory would be")
    cfg = WorldConfig(kind="indoor", seed=1, **SMALL)
    _same(load_or_make_world(cfg, {"MONOFLIGHT_CACHE_DIR": str(blocker)}), make_world(cfg))


def test_default_directory_order(tmp_path: Path) -> None:
    assert cache_dir({"MONOFLIGHT_CACHE_DIR": "/a"}) == Path("/a/worlds")
    assert cache_dir({"XDG_CACHE_HOME": "/b"}) == Path("/b/monoflight/worlds")
    assert cache_dir({}) == Path.home() / ".cache" / "monoflight" / "worlds"
