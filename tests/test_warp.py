"""The warp backend (NVIDIA Warp kernels, run here on their CPU device) against the ray caster: the same pixels.

Both cast every pixel-centre ray, take the nearest hit from either side and shade it with the same tables
and arithmetic, so they differ only by float rounding in the ray-triangle tests (Embree's and Warp's
barycentric coordinates). The tolerance: hit or miss the same on at least 99.99 % of pixels, depth within 1e-4 m where both hit, RGB within 1 on at least 99.99 % of the
pixels and equal on at least 99.5 %. Measured (Warp 1.20.1, CPU device) on the demo house, a glb with node
transforms, glTF samplers of every kind, a far checker floor, without mipmaps, supersampled and in a ray-cast
equirect: hit or miss the same on every pixel, depth within 1.2e-5 m (at 40 m), RGB within 1 on every pixel
and equal on 99.59-99.99 % of them.
"""
import math

import numpy as np
import pytest

from dataforge.errors import InputError
from dataforge.geometry import Camera, Pose, View, rotation_x, rotation_y
from dataforge.panorama import cubemap_views, equirect_rays
from dataforge.render import check_renderer, create_renderer
from dataforge.scenes import MeshPart, Scene, load_scene
from render_helpers import SENSOR_HEIGHT, demo_house

pytest.importorskip("warp", reason="the warp backend needs warp-lang (pip install 'dataforge[gpu]')")

FACE = Camera(224, 224, 90.0)


def crates(path):
    poses = [Pose([0.2, 0.0, 0.1], 0.3), Pose([0.0, 0.0, -0.5], 2.0)]
    return load_scene(path), [view for pose in poses for view in cubemap_views(pose, 160, SENSOR_HEIGHT)]


def sampler_quads(path):
    """Quads with nearest / mirrored / clamped / levels-picked samplers, seen near and far."""
    views = [View([x, 1.25, z], rotation_y(yaw) @ rotation_x(pitch), Camera(160, 120, 90.0))
             for x, z, yaw, pitch in [(0, 0, 0, 0), (0, 0, 0.5, -0.2), (0, 0, -0.6, 0), (1, 1, 0.2, -0.4),
                                      (-1, 2, -0.3, 0.1), (0, -1, -1.0, 0)]]
    return load_scene(path), views


def checker_floor():
    """An 80 x 80 m floor of 15.6 cm checks seen from 1.25 m, looking 17 degrees down: every mip level."""
    half = 40.0
    checks = np.repeat(((np.add.outer(np.arange(128) // 8, np.arange(128) // 8) % 2) * 200 + 30)
                       .astype(np.uint8)[..., None], 3, axis=2)
    corners = np.array([[-half, 0, half], [half, 0, half], [half, 0, -half], [-half, 0, -half]], np.float32)
    floor = MeshPart(corners, np.array([[0, 1, 2], [0, 2, 3]], np.int32), np.zeros(3, np.uint8),
                     uv=corners[:, [0, 2]] * np.float32([1, -1]) / 2.5, texture=checks)
    views = [View([0.03, SENSOR_HEIGHT, 0.07], rotation_y(yaw) @ rotation_x(-0.3), FACE) for yaw in (0.1, 2.0)]
    return Scene([floor], path="checker-floor"), views


@pytest.fixture(scope="module", params=["demo house", "crates glb", "sampler quads", "checker floor"])
def agreement_scene(request, scene_textured_glb, tex_transformed_glb):
    return {"demo house": demo_house, "checker floor": checker_floor,
            "crates glb": lambda: crates(scene_textured_glb),
            "sampler quads": lambda: sampler_quads(tex_transformed_glb[0])}[request.param]()


def cuda_devices() -> int:
    from dataforge.render import warp_backend

    warp_backend.start_warp()
    return warp_backend.wp.get_cuda_device_count()


def assert_same_pixels(expected, actual):
    """``actual`` (RGB, depth or t) is ``expected`` within this module's tolerance."""
    (rgb, depth), (rgb_warp, depth_warp) = expected, actual
    hit, hit_warp = depth > 0, depth_warp > 0
    assert (hit == hit_warp).mean() >= 0.9999
    both = hit & hit_warp
    assert both.any() and np.abs(depth - depth_warp)[both].max() <= 1e-4
    difference = np.abs(rgb.astype(np.int16) - rgb_warp).max(axis=-1)
    assert (difference <= 1).mean() >= 0.9999
    assert (difference == 0).mean() >= 0.995


@pytest.mark.parametrize("device", ["cpu", "cuda"])
def test_renders_the_pixels_raycast_renders(agreement_scene, device):
    """On the CPU device everywhere; on a CUDA device where there is one (the same kernels through NVRTC)."""
    if device == "cuda" and cuda_devices() == 0:
        pytest.skip("no CUDA device here")
    scene, views = agreement_scene
    with create_renderer("raycast", scene) as raycast, create_renderer("warp", scene, device=device) as warp:
        expected, actual = raycast.render(views), warp.render(views)
    assert actual[0].shape == expected[0].shape and actual[0].dtype == np.uint8
    assert actual[1].shape == expected[1].shape and actual[1].dtype == np.float32
    assert_same_pixels(expected, actual)


def test_without_mipmaps_and_supersampled_it_still_renders_raycasts_pixels(scene_textured_glb):
    scene, views = crates(scene_textured_glb)
    views = [View(v.origin, v.rotation, Camera(96, 96, 90.0)) for v in views[:4]]
    for settings in ({"texture_lod": False}, {"supersample": 2}):
        with create_renderer("raycast", scene, **settings) as raycast, \
                create_renderer("warp", scene, device="cpu", **settings) as warp:
            assert_same_pixels(raycast.render(views), warp.render(views))


def test_casts_an_equirect_as_raycast_does(scene_textured_glb):
    """``cast_rays`` with unit directions and a cone spread (the equirect's ray-cast panorama), and without."""
    scene = load_scene(scene_textured_glb)
    origins, directions = equirect_rays(Pose([0.3, 0.0, -0.2], 0.4), 64, 128, SENSOR_HEIGHT)
    with create_renderer("raycast", scene) as raycast, create_renderer("warp", scene, device="cpu") as warp:
        for spread in (math.pi / 64, 0.0):
            assert_same_pixels(raycast.cast_rays(origins, directions, spread),
                               warp.cast_rays(origins, directions, spread))


def test_one_render_call_is_one_launch_for_every_view(scene_textured_glb, monkeypatch):
    from dataforge.render import warp_backend

    scene, views = crates(scene_textured_glb)
    launches = []
    launch = warp_backend.wp.launch
    monkeypatch.setattr(warp_backend.wp, "launch", lambda kernel, dim, **kw: (launches.append(dim),
                                                                              launch(kernel, dim, **kw)))
    small = [View(v.origin, v.rotation, Camera(32, 24, 90.0)) for v in views]
    with create_renderer("warp", scene, device="cpu") as warp:
        rgb, _ = warp.render(small)
    assert launches == [(len(views), 32 * 24)] and rgb.shape == (len(views), 24, 32, 3)


def test_the_device_string_names_warp_and_the_device():
    scene, _ = checker_floor()
    with create_renderer("warp", scene, device="cpu") as warp:
        assert warp.device == check_renderer("warp", {"device": "cpu"}) == f"warp {_warp_version()} cpu"


def _warp_version():
    import warp

    return warp.__version__


@pytest.mark.slow
def test_a_build_on_the_cpu_device_records_the_device(tmp_path, eco_small, eco_cache, monkeypatch):
    """In two spawned workers, each of which records its device."""
    from pathlib import Path

    from dataforge.builder import build
    from dataforge.description import DatasetDescription
    from dataforge.recipe import load_recipe

    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    overrides = {**eco_small, "inputs.synthetic.episodes": 2, "inputs.limit": 2, "output.shard_bytes": "100KB",
                 "renderer.name": "warp", "renderer.settings": {"device": "cpu"}}
    summary = build(recipe.with_overrides(out=tmp_path / "warp", overrides=overrides), progress=False, workers=2)
    assert summary.shards >= 2 and summary.samples > 0
    renderer = DatasetDescription.read(summary.out_dir).renderer  # each worker's device, once
    assert (renderer.name, renderer.devices) == ("warp", (f"warp {_warp_version()} cpu",))


def test_a_cuda_device_that_does_not_start_is_one_line_naming_the_setting():
    if cuda_devices() > 0:
        pytest.skip("this machine has a CUDA device")
    scene, _ = checker_floor()
    for start in (lambda: create_renderer("warp", scene), lambda: check_renderer("warp", {})):
        with pytest.raises(InputError) as caught:
            start()
        assert caught.value.field == "renderer.settings.device"
        assert "cannot start device 'cuda'" in caught.value.message and "device: cpu" in caught.value.message
        assert "\n" not in caught.value.one_line()


def test_a_build_asking_for_cuda_where_none_starts_fails_in_one_line_and_writes_nothing(tmp_path, capsys,
                                                                                      eco_cache, monkeypatch):
    from build_helpers import run_cli, small_recipe

    if cuda_devices() > 0:
        pytest.skip("this machine has a CUDA device")
    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    recipe = small_recipe(tmp_path, {"renderer.name": "warp"})
    code, errors, _ = run_cli(capsys, "build", recipe)
    assert code == 2 and len(errors) == 1
    assert errors[0].startswith(f"dataforge: error: {recipe}: renderer.settings.device: the warp renderer cannot "
                                "start device 'cuda' (Warp found 0 CUDA devices")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("device", ["gpu", "cuda:x", 0])
def test_a_device_setting_that_names_no_device_is_rejected(device):
    with pytest.raises(InputError) as caught:
        create_renderer("warp", checker_floor()[0], device=device)
    assert caught.value.field == "renderer.settings.device" and "cuda:N" in caught.value.message


@pytest.mark.slow
def test_the_gpu_benchmark_runs_tiny_on_the_cpu_device():
    """benchmarks/gpu.py, as run on a GPU machine but tiny and on Warp's CPU device: the device, then each
    scene's builds side by side with their time split, warp alone, and the speed-up against raycast."""
    import re
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu.py"
    done = subprocess.run([sys.executable, str(script), "--device", "cpu", "--tiny", "--backends", "warp,raycast"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith(f"device: warp {_warp_version()} cpu; CPU: ")
    assert lines[1].split()[:8] == ["scene", "backend", "wrk", "samples/s", "render", "encode", "write", "other"]
    rows = [re.match(r"(demo house|MP3D-size stand-in) +(warp cpu|raycast cpu) +1 +([\d.]+) +([\d.]+) +([\d.]+) "
                     r"+([\d.]+) +([\d.]+) +(\d+)$", line) for line in lines[2:6]]
    assert [(m[1], m[2]) for m in rows] == [("demo house", "warp cpu"), ("demo house", "raycast cpu"),
                                            ("MP3D-size stand-in", "warp cpu"), ("MP3D-size stand-in", "raycast cpu")]
    assert all(float(m[3]) > 0 and float(m[4]) > 0 and int(m[8]) > 0 for m in rows)
    assert lines[6].startswith("warp alone, demo house (3576 triangles): ")
    assert "GPU memory: none (CPU device)" in lines[7]
    assert re.match(r"MP3D-size stand-in: warp [\d.]+ samples/s = [\d.]+x raycast on 1 cores; goal", lines[-1])


@pytest.mark.slow
def test_the_kernels_compile_for_a_cuda_gpu_without_one(tmp_path):
    """NVRTC (in the warp-lang wheel) compiles the module for an H100 (sm_90) here, with no GPU or driver: a
    kernel that only the CUDA compiler rejects fails on every machine, not first on a GPU node."""
    import warp

    from dataforge.render import warp_backend

    warp_backend.start_warp()
    compiled = warp.compile_aot_module(warp_backend, arch=90, module_dir=tmp_path, use_ptx=False)
    assert [path.suffixes[-2:] for path in compiled] == [[".sm90", ".cubin"]]
    assert compiled[0].stat().st_size > 0
