"""The decoded-scene cache: a scene's arrays written once per scene file, memory-mapped read-only afterwards;
builds with a warm cache write the bytes a cold one does; an entry that is not whole is decoded again."""
import os
import weakref

import numpy as np
import pytest

from dataforge import scene_cache, scenes, worker
from dataforge.builder import build
from dataforge.errors import InputError
from dataforge.recipe import load_recipe
from dataforge.planning import ShardPlan
from dataforge.scenes import get_scene, load_scene, release_scenes
from dataforge.synthetic import write_house
from build_helpers import DEMO_RECIPE, demo_cache, small_recipe  # noqa: F401


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of this test's own; nothing held from an earlier test."""
    folder = tmp_path / "scene-cache"
    monkeypatch.setenv(scene_cache.CACHE_ENV, str(folder))
    worker.release_scene()
    yield folder
    worker.release_scene()


def entries(folder):
    return sorted(folder.glob(f"*{scene_cache.SUFFIX}"))


def assert_same_parts(got, expected):
    assert len(got.parts) == len(expected.parts)
    for mine, theirs in zip(got.parts, expected.parts):
        for name in ("vertices", "faces", "color", "vertex_colors", "uv", "texture"):
            a, b = getattr(mine, name), getattr(theirs, name)
            assert (a is None) == (b is None), name
            if a is not None:
                assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
        assert (mine.name, mine.texture_sampler) == (theirs.name, theirs.texture_sampler)


def test_a_scene_loads_from_its_entry_mapped_read_only_with_its_mip_levels(cache, tmp_path):
    house = write_house(tmp_path / "house.glb", seed=1, up_axis="z")
    first = get_scene(house, up_axis="z")
    assert len(entries(cache)) == 1
    release_scenes()
    again = get_scene(house, up_axis="z")
    assert again is not first
    assert_same_parts(again, load_scene(house, up_axis="z"))
    textured = [part for part in again.parts if part.texture is not None]
    assert textured
    for part in textured:
        assert not part.texture.flags.writeable and not part.texture.flags.owndata  # a view of the mapping
        height = part.texture.shape[0]
        assert [level.shape[0] for level in part.mip_levels] == [height >> k for k in range(1, height.bit_length())]
        two = part.texture[:2, :2].astype(np.float64).mean(axis=(0, 1))  # the 2 x 2 box mean, rounded
        assert np.abs(part.mip_levels[0][0, 0] - two).max() <= 0.5 + 1e-9


def test_a_killed_writers_temporary_file_is_removed_when_the_entry_is_written(cache, tmp_path):
    house = write_house(tmp_path / "house.glb", seed=1)
    get_scene(house)
    release_scenes()
    (entry,) = entries(cache)
    entry.write_bytes(b"not an entry")  # so that it is written again
    abandoned = cache / f".{entry.name}.99999999.tmp"
    abandoned.write_bytes(b"half an entry")
    get_scene(house)
    assert entries(cache) == [entry] and not abandoned.exists()


def test_another_up_axis_or_an_edited_file_is_another_entry(cache, tmp_path):
    house = write_house(tmp_path / "house.glb", seed=1)
    get_scene(house)
    get_scene(house, up_axis="z")
    assert len(entries(cache)) == 2
    stat = house.stat()
    os.utime(house, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    get_scene(house)
    assert len(entries(cache)) == 3


@pytest.mark.parametrize("damage", ["flip a texture byte", "truncate", "garbage", "change a digit of a shape",
                                    "change a digit of the description"])
def test_an_entry_that_is_not_whole_is_decoded_and_written_again_not_used(cache, tmp_path, damage, caplog):
    house = write_house(tmp_path / "house.glb", seed=2)
    textured = next(i for i, part in enumerate(get_scene(house).parts) if part.texture is not None)
    release_scenes()
    (entry,) = entries(cache)
    data = bytearray(entry.read_bytes())
    if damage == "flip a texture byte":
        arrays, _ = scene_cache.read_entry(entry)
        level0 = arrays[f"{textured}.texture"]
        at = data.find(level0.tobytes())  # where the texture's bytes lie in the file
        del arrays, level0
        data[at + 100] ^= 0xFF
    elif damage == "truncate":
        del data[len(data) // 2:]
    elif damage.startswith("change a digit"):  # still JSON, and an array's bytes still match their CRC-32
        key = b'"shape": [' if damage.endswith("shape") else b'"mip_levels": '
        at = data.index(key) + len(key)
        data[at] = ord("1") if data[at] != ord("1") else ord("2")
    else:
        data[:] = b"not an entry at all"
    entry.write_bytes(bytes(data))
    loaded = get_scene(house)
    assert_same_parts(loaded, load_scene(house))
    assert "decoding the scene again" in caplog.text
    assert scene_cache.read_entry(entry) is not None  # written again, whole


def test_a_build_with_a_warm_cache_writes_the_bytes_of_one_with_a_cold_cache_and_decodes_nothing(
        cache, tmp_path, monkeypatch):
    for name in ("cold", "warm", "off"):
        (tmp_path / name).mkdir()
    cold = build(small_recipe(tmp_path / "cold"), limit=2, progress=False)
    written = {entry: (entry.stat().st_ino, entry.stat().st_mtime_ns) for entry in entries(cache)}
    assert len(written) == 2  # the scene's arrays, the raycast renderer's tables
    worker.release_scene()  # as a fresh worker process: nothing held in memory

    def no_decoding(*args, **kwargs):
        raise AssertionError("a warm cache decodes nothing")

    monkeypatch.setattr(scenes, "load_scene", no_decoding)
    warm = build(small_recipe(tmp_path / "warm"), limit=2, progress=False)
    monkeypatch.undo()
    monkeypatch.setenv(scene_cache.CACHE_ENV, scene_cache.OFF)
    worker.release_scene()
    uncached = build(small_recipe(tmp_path / "off"), limit=2, progress=False)
    assert warm.content_hash == cold.content_hash == uncached.content_hash
    assert {entry: (entry.stat().st_ino, entry.stat().st_mtime_ns) for entry in entries(cache)} == written


def test_a_worker_lets_go_of_a_scene_before_it_loads_the_next(cache, tmp_path):
    recipe = load_recipe(DEMO_RECIPE)
    plans = [ShardPlan(index=i, split="demo", scene_id=f"house_{i}.glb", episodes=[], num_steps=0,
                       scene_path=write_house(tmp_path / f"house_{i}.glb", seed=i)) for i in range(2)]
    worker._renderer(recipe, plans[0])
    held = weakref.ref(get_scene(plans[0].scene_path))
    loads = []
    original = scenes._mapped_scene

    def loading(*args):
        loads.append(held() is None)  # whether the first scene is gone by the time the next one loads
        return original(*args)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(scenes, "_mapped_scene", loading)
        assert worker._renderer(recipe, plans[0]) is worker._renderer(recipe, plans[0])  # kept while the same
        assert loads == []
        worker._renderer(recipe, plans[1])
    assert loads == [True]


def test_the_gl_renderer_uploads_from_the_scenes_arrays_and_keeps_no_copies(cache, tmp_path):
    gl = pytest.importorskip("dataforge.render.gl")
    scene = get_scene(write_house(tmp_path / "house.glb", seed=1))
    mesh = gl.SceneMesh.build(scene, gl.CHUNK_FACES)
    for part, levels in zip(scene.parts, mesh.textures):
        if part.texture is not None:
            assert levels[0] is part.texture


def test_a_cache_folder_that_cannot_be_written_is_a_one_line_error_naming_the_setting(tmp_path, monkeypatch):
    house = write_house(tmp_path / "house.glb", seed=1)
    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv(scene_cache.CACHE_ENV, str(tmp_path / "a-file" / "cache"))
    release_scenes()
    with pytest.raises(InputError, match=f"{scene_cache.CACHE_ENV}: cannot write the decoded-scene cache: .*"
                                         f"set {scene_cache.CACHE_ENV} to another folder, or to off"):
        get_scene(house)


def test_the_raycast_shading_tables_are_shared_through_the_cache_and_render_the_same(cache, tmp_path):
    from dataforge.geometry import Pose
    from dataforge.panorama import cubemap_views
    from dataforge.render import create_renderer

    house = write_house(tmp_path / "house.glb", seed=1)
    views = cubemap_views(Pose([1.0, 0.0, 1.0], 0.4), 32, 1.25)
    with create_renderer("raycast", load_scene(house)) as uncached:
        expected = uncached.render(views)
    scene = get_scene(house)
    with create_renderer("raycast", scene) as first:  # writes the tables next to the scene's entry
        first.render(views)
    assert len(entries(cache)) == 2
    with create_renderer("raycast", scene) as second:
        tables = second._colors
        assert not tables.face_affine.flags.owndata and not tables.face_affine.flags.writeable  # mapped
        got = second.render(views)
    np.testing.assert_array_equal(got[0], expected[0])
    np.testing.assert_array_equal(got[1], expected[1])


def _load_at_once(barrier, house, results):
    barrier.wait()  # both start on the cold cache together
    scene = get_scene(house)
    results.put([np.asarray(part.texture).tobytes() for part in scene.parts if part.texture is not None])


def test_two_processes_loading_a_scene_at_once_on_a_cold_cache_decode_it_once(cache, tmp_path, monkeypatch):
    import multiprocessing

    house = write_house(tmp_path / "house.glb", seed=4)
    decodes = tmp_path / "decodes"
    real_load = scenes.load_scene

    def counted_load(path, up_axis="y"):
        with open(decodes, "a") as log:  # O_APPEND: one line per decode, from either process
            log.write(f"{os.getpid()}\n")
        return real_load(path, up_axis)

    monkeypatch.setattr(scenes, "load_scene", counted_load)
    context = multiprocessing.get_context("fork")  # the children keep the counting load_scene
    barrier, results = context.Barrier(2), context.Queue()
    workers = [context.Process(target=_load_at_once, args=(barrier, house, results)) for _ in range(2)]
    for process in workers:
        process.start()
    textures = [results.get(timeout=120) for _ in workers]
    for process in workers:
        process.join(timeout=120)
        assert process.exitcode == 0

    assert len(decodes.read_text().splitlines()) == 1  # the other waited for the entry and mapped it
    expected = [part.texture.tobytes() for part in real_load(house).parts if part.texture is not None]
    assert textures == [expected, expected]
    assert len(entries(cache)) == 1 and scene_cache.read_entry(entries(cache)[0]) is not None


def test_the_cache_folder_is_the_setting_a_blank_one_the_default_and_off_none(tmp_path, monkeypatch):
    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "root"))
    for setting, folder in ((f" {tmp_path / 'mine'} ", tmp_path / "mine"), ("  ", tmp_path / "root" / "scenes"),
                            (" OFF ", None)):
        monkeypatch.setenv(scene_cache.CACHE_ENV, setting)
        assert scene_cache.cache_folder() == folder, setting
