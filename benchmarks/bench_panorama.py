"""Speed of the panorama conversions (against py360convert) and of the depth and image codecs; with
``--equirect-sizes``, how well ray-cast equirects of several heights match the ray-cast cube faces.

    python benchmarks/bench_panorama.py [--repeat 10]
    python benchmarks/bench_panorama.py --equirect-sizes 2 2.5 3.1416 [--face-size 224]
    python benchmarks/bench_panorama.py --equirect-sources [--face-size 224] [--poses 3]

Prints median milliseconds per call; first calls (which build and cache the remap tables) are listed apart.
``--equirect-sizes`` takes heights in units of the face size, renders the demo house's room centres with
``raycast`` and prints, per height, the share of face pixels that the equirect projected onto the faces
(py360convert e2p) matches within 10/255, and the CPU time per equirect against a cubemap's.
``--equirect-sources`` compares two ways for ``raycast`` to make the default equirect of ``--face-size`` faces
(ceil(pi x face) x twice that): casting its rays directly, and rendering the six cube faces (at some size and
supersampling) resampled into it as ``gl`` and ``pybullet`` do; each against a reference cast at 3 x 3 rays per
pixel and box-filtered: mean absolute RGB error, the share of pixels within 10/255 and the CPU time.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np
import py360convert

from dataforge import depth, images, panorama
from dataforge.panorama import CUBE_FACES

PY360_KEYS = {"left": "L", "front": "F", "right": "R", "back": "B", "up": "U", "down": "D"}


def median_ms(fn, repeat):
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def first_ms(fn):
    start = time.perf_counter()
    result = fn()
    return 1e3 * (time.perf_counter() - start), result


def synthetic_equirect(height, width):
    """A smooth colour field over the sphere with a 10-degree checkerboard of edges on top, and a range map."""
    dirs = panorama.equirect_directions(height, width)
    lon = np.arctan2(dirs[..., 0], -dirs[..., 2])
    lat = np.arcsin(dirs[..., 1])
    checker = ((np.floor(lon / math.radians(10)) + np.floor(lat / math.radians(10))) % 2)[..., None]
    rgb = (dirs * 0.5 + 0.5) * 200 + 55 * checker
    distance = 2.0 + 1.5 * np.cos(3 * lon) * np.cos(lat)
    return rgb.astype(np.uint8), distance.astype(np.float32)


def bench_conversions(repeat, height=1024, width=2048, face_size=512):
    rgb, distance = synthetic_equirect(height, width)
    print(f"equirect {height}x{width} -> six {face_size}x{face_size} faces (RGB uint8, bilinear)")
    ours_first, ours = first_ms(lambda: panorama.equirect_to_faces(rgb, face_size, CUBE_FACES))
    ref_first, ref = first_ms(lambda: py360convert.e2c(rgb, face_size, cube_format="dict"))
    ours_ms = median_ms(lambda: panorama.equirect_to_faces(rgb, face_size, CUBE_FACES), repeat)
    ref_ms = median_ms(lambda: py360convert.e2c(rgb, face_size, cube_format="dict"), repeat)
    print(f"  dataforge.equirect_to_faces  {ours_ms:8.1f} ms   (first call {ours_first:.0f} ms)")
    print(f"  py360convert.e2c             {ref_ms:8.1f} ms   (first call {ref_first:.0f} ms)")
    diff = np.stack([np.abs(ours[i].astype(int) - ref[PY360_KEYS[n]]) for i, n in enumerate(CUBE_FACES)])
    print(f"  |ours - py360| RGB levels: max {diff.max()}, mean {diff.mean():.2f}, "
          f"99th percentile {np.percentile(diff, 99):.0f} (face pixel centres differ by up to half a pixel)")

    ours_d = panorama.equirect_to_faces(distance, face_size, CUBE_FACES, interpolation="linear")
    ref_d = py360convert.e2c(distance, face_size, cube_format="dict")
    rel = np.stack([np.abs(ours_d[i] / ref_d[PY360_KEYS[n]] - 1) for i, n in enumerate(CUBE_FACES)])
    depth_ms = median_ms(lambda: panorama.equirect_to_faces(distance, face_size, CUBE_FACES), repeat)
    print(f"  float32 range, nearest: {depth_ms:.1f} ms; linear vs py360 relative difference: "
          f"max {rel.max():.2e}, mean {rel.mean():.2e}")

    faces_list = [ours[i] for i in range(6)]
    py360_order = [faces_list[CUBE_FACES.index(n)] for n in ("front", "right", "back", "left", "up", "down")]
    back_ms = median_ms(lambda: panorama.faces_to_equirect(ours, height, width), repeat)
    ref_back_ms = median_ms(lambda: py360convert.c2e(py360_order, height, width, cube_format="list"), repeat)
    back = panorama.faces_to_equirect(ours, height, width)
    err = np.abs(back.astype(int) - rgb)
    print(f"six faces -> equirect: dataforge {back_ms:.1f} ms, py360convert.c2e {ref_back_ms:.1f} ms; "
          f"round trip |x - x'|: mean {err.mean():.2f}, 99th percentile {np.percentile(err, 99):.0f} levels")


def bench_depth(repeat):
    _, distance = synthetic_equirect(512, 1024)
    smooth = panorama.equirect_to_faces(distance, 224)  # (4, 224, 224), like a panorama's four faces
    noise = np.random.default_rng(0).uniform(0.3, 9.5, smooth.shape).astype(np.float32)  # worst case for JPEG
    print("depth 4x224x224 (smooth faces / per-pixel noise)")
    for mode in ("linear", "inverse", "log"):
        enc = depth.DepthEncoding(mode, 0.25 if mode != "linear" else 0.0, 10.0, "turbo")
        timings = []
        for d in (smooth, noise):
            rgb = depth.encode_rgb(d, enc)
            depth.decode_rgb(rgb, enc)  # builds the decoder once
            jpeg = np.stack([images.decode_image(images.encode_image(x, "jpeg", 95)) for x in rgb])
            timings.append((median_ms(lambda: depth.encode_rgb(d, enc), repeat),
                            median_ms(lambda: depth.decode_rgb(rgb, enc), repeat),
                            median_ms(lambda: depth.decode_rgb(jpeg, enc), repeat)))
        (e1, l1, j1), (e2, l2, j2) = timings
        print(f"  {mode:8s} turbo: encode_rgb {e1:4.1f} / {e2:4.1f} ms, decode_rgb lossless {l1:4.1f} / {l2:4.1f} ms, "
              f"after JPEG q95 {j1:4.1f} / {j2:4.1f} ms")
    mm = depth.encode_mm(smooth)
    print(f"  encode_mm {median_ms(lambda: depth.encode_mm(smooth), repeat):.1f} ms, "
          f"decode_mm {median_ms(lambda: depth.decode_mm(mm), repeat):.1f} ms")


def bench_images(repeat):
    rgb, distance = synthetic_equirect(256, 512)
    face = panorama.equirect_to_faces(rgb, 224, ("front",))[0]
    mm = depth.encode_mm(panorama.equirect_to_faces(distance, 224, ("front",))[0])
    print("image codecs, one 224x224 face")
    for codec, quality, image in (("jpeg", 95, face), ("webp", 90, face), ("png", None, face), ("png", None, mm)):
        data = images.encode_image(image, codec, quality)
        label = f"{codec} {'uint16' if image.dtype == np.uint16 else 'RGB'}"
        print(f"  {label:12s} encode {median_ms(lambda: images.encode_image(image, codec, quality), repeat):5.2f} ms, "
              f"decode {median_ms(lambda: images.decode_image(data), repeat):5.2f} ms, {len(data) / 1024:6.1f} KiB")


def bench_equirect_sizes(heights_per_face, face_size, sensor_height_m=1.25):
    import tempfile
    from pathlib import Path

    from dataforge.geometry import Pose
    from dataforge.render import create_renderer
    from dataforge.scenes import load_scene
    from dataforge.synthetic import make_house, write_demo

    scenes_root, _ = write_demo(Path(tempfile.mkdtemp()), seed=0, num_episodes=1, up_axis="y")
    poses = [Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k) for k, room in enumerate(make_house(0).rooms)]
    fov_deg = math.degrees(2 * math.atan((face_size - 1) / face_size))  # e2p's pixels span linspace(-x, x)
    yaws_deg = {"left": -90, "front": 0, "right": 90, "back": 180}
    print(f"equirect vs {face_size} px cubemap faces, demo house, {len(poses)} room centres, raycast")
    with create_renderer("raycast", load_scene(scenes_root / "demo" / "house_0" / "house_0.glb")) as renderer:
        start = time.process_time()
        cubemaps = [panorama.render_cubemap(renderer, pose, face_size, sensor_height_m)[0] for pose in poses]
        print(f"  cubemap (4 faces)              {1e3 * (time.process_time() - start) / len(poses):6.0f} ms CPU")
        for per_face in heights_per_face:
            height, agree, cpu_s = math.ceil(per_face * face_size), [], 0.0
            for pose, faces in zip(poses, cubemaps):
                start = time.process_time()
                equirect, _ = panorama.render_equirect(renderer, pose, height, 2 * height, sensor_height_m)
                cpu_s += time.process_time() - start
                for face, name in zip(faces, panorama.FACE_NAMES):
                    projected = py360convert.e2p(equirect, fov_deg, yaws_deg[name], 0, (face_size, face_size))
                    agree.append((np.abs(projected.astype(int) - face).max(axis=-1) <= 10).mean())
            print(f"  equirect {height:4d} x {2 * height:4d} ({per_face:<6.4g}x face) {1e3 * cpu_s / len(poses):6.0f} ms CPU, "
                  f"{100 * np.mean(agree):.1f}% of face pixels within 10/255 (worst face {100 * np.min(agree):.1f}%)")


def bench_equirect_sources(face_size, num_poses, sensor_height_m=1.25, reference_k=3):
    import tempfile
    from pathlib import Path

    from dataforge.geometry import Pose
    from dataforge.recipe import default_equirect_height
    from dataforge.render import cast_pixel_rays, create_renderer
    from dataforge.render.shading import box_filter
    from dataforge.scenes import load_scene
    from dataforge.synthetic import make_house, write_demo

    scenes_root, _ = write_demo(Path(tempfile.mkdtemp()), seed=0, num_episodes=1, up_axis="y")
    scene = load_scene(scenes_root / "demo" / "house_0" / "house_0.glb")
    poses = [Pose([room.centre[0], 0.0, room.centre[1]], 0.7 * k)
             for k, room in enumerate(make_house(0).rooms)][:num_poses]
    height = default_equirect_height(face_size)
    width = 2 * height

    def direct(renderer, pose, k=1):
        origins, dirs = panorama.equirect_rays(pose, k * height, k * width, sensor_height_m)
        rgb, _ = cast_pixel_rays(renderer, origins, dirs, max(math.pi / height, 2 * math.pi / width) / k)
        return rgb if k == 1 else box_filter(rgb[None], k)[0]

    def from_faces(renderer, pose, size):
        rgb, _ = panorama.render_cubemap(renderer, pose, size, sensor_height_m, CUBE_FACES)
        return panorama.faces_to_equirect(rgb, height, width)

    big_face = math.ceil(width / math.pi)
    methods = [("direct cast (the default)", 1, lambda r, p: direct(r, p), height * width),
               ("direct cast, 2 x 2 rays a pixel", 1, lambda r, p: direct(r, p, 2), 4 * height * width)]
    for size in (face_size, big_face):
        for k in (1, 2):
            methods.append((f"6 faces {size} px, supersample {k}, resampled", k,
                            (lambda s: lambda r, p: from_faces(r, p, s))(size), 6 * (k * size) ** 2))
    print(f"equirect {height} x {width} from {face_size} px faces, demo house, {len(poses)} room centres, "
          f"raycast; reference: {reference_k} x {reference_k} rays a pixel, box-filtered")
    renderers = {}
    with create_renderer("raycast", scene) as plain:
        references = [direct(plain, pose, reference_k) for pose in poses]
        panorama.render_cubemap(plain, poses[0], face_size, sensor_height_m)
        start = time.process_time()
        for pose in poses:
            panorama.render_cubemap(plain, pose, face_size, sensor_height_m)
        print(f"  {'for scale: the cubemap (4 faces, no equirect)':42s} {4 * face_size ** 2 / 1e6:5.2f} M rays "
              f"{1e3 * (time.process_time() - start) / len(poses):6.0f} ms CPU")
        for label, k, make, rays in methods:
            renderer = renderers.setdefault(k, plain if k == 1 else create_renderer("raycast", scene, supersample=k))
            make(renderer, poses[0])  # caches (ray tables, remap maps) built outside the timing
            errors, within, cpu_s = [], [], 0.0
            for pose, reference in zip(poses, references):
                start = time.process_time()
                image = make(renderer, pose)
                cpu_s += time.process_time() - start
                diff = np.abs(image.astype(int) - reference)
                errors.append(diff.mean())
                within.append((diff.max(axis=-1) <= 10).mean())
            print(f"  {label:42s} {rays / 1e6:5.2f} M rays {1e3 * cpu_s / len(poses):6.0f} ms CPU   "
                  f"mean |error| {np.mean(errors):5.2f} levels, {100 * np.mean(within):5.1f}% within 10/255")
        for renderer in renderers.values():
            if renderer is not plain:
                renderer.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=10)
    parser.add_argument("--equirect-sizes", type=float, nargs="+", metavar="HEIGHT_PER_FACE")
    parser.add_argument("--face-size", type=int, default=224)
    parser.add_argument("--equirect-sources", action="store_true")
    parser.add_argument("--poses", type=int, default=3)
    args = parser.parse_args()
    if args.equirect_sources:
        bench_equirect_sources(args.face_size, args.poses)
        return
    if args.equirect_sizes:
        bench_equirect_sizes(args.equirect_sizes, args.face_size)
        return
    bench_conversions(args.repeat)
    bench_depth(args.repeat)
    bench_images(args.repeat)


if __name__ == "__main__":
    main()
