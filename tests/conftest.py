# ---------------------------------------------------------------------------------------------------------
# Trajectory fixtures (prefix traj_): the real R2R-CE val_seen split and small synthetic episode files.
import pytest


@pytest.fixture(scope="session")
def traj_r2r_ce_dir():
    """The R2R-CE data directory (holding val_seen/), from DATAFORGE_R2R_CE_DIR or <repo>/../shared/data/r2r_ce;
    skips when absent."""
    import os
    from pathlib import Path

    default = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "r2r_ce"
    path = Path(os.environ.get("DATAFORGE_R2R_CE_DIR") or default)
    if not (path / "val_seen" / "val_seen.json.gz").is_file():
        pytest.skip(f"R2R-CE val_seen not found under {path} (set DATAFORGE_R2R_CE_DIR)")
    return path


@pytest.fixture(scope="session")
def traj_val_seen(traj_r2r_ce_dir):
    """All R2R-CE val_seen episodes with their ground truth, read once per session."""
    from dataforge.trajectories import read_r2r_ce

    return list(read_r2r_ce(traj_r2r_ce_dir, "val_seen"))


@pytest.fixture
def traj_vlnce_episode():
    """Factory ``make(episode_id=7, turn_deg=30.0, **fields) -> (record, gt_entry)`` of a VLN-CE episode:
    start (1, 0.5, 2) facing -Z, actions F F L F R F STOP, locations worked out by hand for 0.25 m steps."""
    import math

    def make(episode_id=7, turn_deg=30.0, **fields):
        side, ahead = 0.25 * math.sin(math.radians(turn_deg)), 0.25 * math.cos(math.radians(turn_deg))
        locations = [[1.0, 0.5, 2.0], [1.0, 0.5, 1.75], [1.0, 0.5, 1.5], [1.0 - side, 0.5, 1.5 - ahead],
                     [1.0 - side, 0.5, 1.25 - ahead]]
        record = {
            "episode_id": episode_id, "trajectory_id": 70 + episode_id if isinstance(episode_id, int) else "t",
            "scene_id": "mp3d/synthScan/synthScan.glb",
            "start_position": [1.0, 0.5, 2.0], "start_rotation": [0.0, 0.0, 0.0, 1.0],
            "info": {"geodesic_distance": 1.1},
            "goals": [{"position": locations[-1], "radius": 3.0}],
            "instruction": {"instruction_text": "Walk ahead, veer left, then right and stop."},
            "reference_path": [locations[0], locations[2], locations[-1]],
        }
        record.update(fields)
        gt = {"actions": [1, 1, 2, 1, 3, 1, 0], "locations": locations, "forward_steps": 4}
        return record, gt

    return make


@pytest.fixture
def traj_write(tmp_path):
    """``write(relative_path, obj) -> Path``: JSON into tmp_path, gzipped when the name ends in .gz; bytes
    are written as they are, a list of objects to a .jsonl[.gz] name becomes one JSON object per line."""
    import gzip
    import json

    def write(relative_path, obj):
        path = tmp_path / relative_path
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(obj, bytes):
            data = obj
        elif ".jsonl" in path.name:
            data = "".join(json.dumps(line) + "\n" for line in obj).encode()
        else:
            data = json.dumps(obj).encode()
        path.write_bytes(gzip.compress(data) if path.suffix == ".gz" and not isinstance(obj, bytes) else data)
        return path

    return write


# ---------------------------------------------------------------------------------------------------------
# Scene fixtures (prefix scene_): the procedural demo house and its episodes.
@pytest.fixture(scope="session")
def scene_demo(tmp_path_factory):
    """The demo bundle for seed 0 with 12 episodes, Y-up: (scenes_root, episodes_dir), written once."""
    from dataforge.synthetic import write_demo

    return write_demo(tmp_path_factory.mktemp("scene_demo"), seed=0, num_episodes=12, up_axis="y")


@pytest.fixture(scope="session")
def scene_demo_episodes(scene_demo):
    """(episode file content, ground-truth file content) of ``scene_demo``, parsed JSON."""
    import gzip
    import json

    _, episodes_dir = scene_demo
    return tuple(json.loads(gzip.decompress((episodes_dir / "demo" / name).read_bytes()))
                 for name in ("demo.json.gz", "demo_gt.json.gz"))


@pytest.fixture(scope="session")
def scene_floors(tmp_path_factory):
    """The multi-level scenes of ``dataforge.synthetic.floors``, written once: kind -> (scenes_root,
    episodes_dir, jsonl file, loaded Scene, Floors layout)."""
    from dataforge.scenes import load_scene
    from dataforge.synthetic.floors import KINDS, make_floors, write_floors

    written = {}
    for kind in KINDS:
        scenes_root, episodes_dir, jsonl = write_floors(tmp_path_factory.mktemp(f"scene_floors_{kind}"), kind)
        scene = load_scene(scenes_root / "floors" / kind / f"{kind}.glb")
        written[kind] = (scenes_root, episodes_dir, jsonl, scene, make_floors(kind))
    return written


# ---------------------------------------------------------------------------------------------------------
# Ecosystem fixtures (prefix eco_): small datasets built once per session, to read, preview and inspect.
ECO_SMALL = {"inputs.synthetic.episodes": 3, "inputs.limit": 2, "panorama.face_size": 40, "camera.width": 48,
             "camera.height": 36, "history.frames": 4}


@pytest.fixture
def eco_small():
    """The dotted recipe overrides that make ``eco_cubemap`` small, to build variants of it."""
    return dict(ECO_SMALL)


@pytest.fixture(scope="session")
def eco_cache(tmp_path_factory):
    """A session DATAFORGE_CACHE folder, so builds of the demo recipe leave nothing in the home folder."""
    return tmp_path_factory.mktemp("eco_cache")


def _eco_build_demo(tmp_path_factory, cache, name, overrides):
    from dataforge.builder import build
    from dataforge.recipe import load_recipe
    from pathlib import Path

    recipe = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
    out = tmp_path_factory.mktemp(name) / "dataset"
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("DATAFORGE_CACHE", str(cache))
        build(load_recipe(recipe).with_overrides(out=out, overrides={**ECO_SMALL, **overrides}), progress=False)
    return out


@pytest.fixture(scope="session")
def eco_cubemap(tmp_path_factory, eco_cache):
    """The demo recipe built small: 2 episodes, 40 px cube faces, a 48x36 monocular camera, 4 history frames."""
    return _eco_build_demo(tmp_path_factory, eco_cache, "eco_cubemap", {})


@pytest.fixture(scope="session")
def eco_equirect(tmp_path_factory, eco_cache):
    """Like ``eco_cubemap`` with a 48x24 equirect panorama and history stored as step references."""
    return _eco_build_demo(tmp_path_factory, eco_cache, "eco_equirect", {
        "panorama.format": "equirect", "panorama.equirect_height": 24, "history.storage": "reference"})


@pytest.fixture(scope="session")
def eco_frames(tmp_path_factory, eco_cache):
    """Like ``eco_cubemap`` at primitive granularity, without panorama: a steps row at every frame and the
    table frames (one row per primitive action)."""
    return _eco_build_demo(tmp_path_factory, eco_cache, "eco_frames", {
        "step_rows": "primitive", "panorama.enabled": False, "tasks": ["action"]})


@pytest.fixture(scope="session")
def eco_merged_frames(tmp_path_factory, eco_cache):
    """Like ``eco_cubemap`` with merged-step rows, the table frames and lossless depth (``depth.raw_mm``:
    the frames' monocular depth too), without panorama."""
    return _eco_build_demo(tmp_path_factory, eco_cache, "eco_merged_frames", {
        "output.frames_table": True, "depth.raw_mm": True, "panorama.enabled": False, "tasks": ["action"]})


@pytest.fixture(scope="session")
def eco_waypoints(tmp_path_factory, scene_demo):
    """A dataset with two splits (train: 3 episodes, val: 1) in two scenes, read from a waypoints CSV by the
    custom reader examples/waypoints_reader.py: ``(dataset_dir, recipe_path)``. Scene ``demo/house_0`` holds
    episodes 1, 2 and 4, scene ``copy/house_copy`` (the same mesh) episode 3, the one of split val."""
    import csv
    from pathlib import Path

    from dataforge.builder import build
    from dataforge.trajectories import read_r2r_ce

    scenes_root, episodes_dir = scene_demo
    root = tmp_path_factory.mktemp("eco_waypoints")
    (root / "scenes" / "copy" / "house_copy").mkdir(parents=True)
    (root / "scenes" / "demo").symlink_to(scenes_root / "demo", target_is_directory=True)
    (root / "scenes" / "copy" / "house_copy" / "house_copy.glb").symlink_to(
        scenes_root / "demo" / "house_0" / "house_0.glb")
    episodes = list(read_r2r_ce(episodes_dir, "demo"))[:4]
    with open(root / "paths.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["episode_id", "split", "scene_id", "instruction", "waypoints"])
        for episode in episodes:
            val = episode.episode_id == "3"
            writer.writerow([episode.episode_id, "val" if val else "", "copy/house_copy/house_copy.glb" if val
                             else episode.scene_id, episode.instruction,
                             "; ".join(" ".join(f"{v:.4f}" for v in p) for p in episode.reference_path)])
    recipe = root / "recipe.yaml"
    recipe.write_text(
        'name: waypoints\n'
        'inputs: {format: "waypoints_reader:read_waypoints", path: paths.csv, scenes_root: scenes, split: train}\n'
        'camera: {width: 32, height: 32}\npanorama: {face_size: 32}\nhistory: {frames: 3}\noutput: {dir: out}\n')
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "examples"))
        patch.chdir(tmp_path_factory.getbasetemp())  # paths in the recipe are relative to its folder, not here
        build(recipe, progress=False)
    return root / "out", recipe


@pytest.fixture
def eco_tiny_recipe(tmp_path, monkeypatch):
    """``make(episodes) -> recipe path``: the demo recipe at 32 px with 2 history frames and one episode per
    shard (many shards, seconds each), its demo bundle cached under tmp_path."""
    from pathlib import Path

    import yaml

    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))

    def make(episodes: int) -> Path:
        recipe = yaml.safe_load((Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml").read_text())
        recipe["inputs"]["synthetic"]["episodes"] = episodes
        recipe["panorama"]["face_size"] = 32
        recipe["camera"].update(width=32, height=32)
        recipe["history"]["frames"] = 2
        recipe["output"]["shard_bytes"] = 1
        recipe["progress"] = False
        path = tmp_path / "tiny.yaml"
        path.write_text(yaml.safe_dump(recipe))
        return path

    return make
@pytest.fixture(scope="session")
def scene_textured_glb(tmp_path_factory):
    """A glb with node transforms: one textured crate instanced at three nodes (moved; turned 30 degrees about
    +Y and scaled 1.5x; tilted 20 degrees about X), a textured floor, a flat PBR box and a vertex-coloured
    sphere, all within 6 m of the origin. Returns its path."""
    import numpy as np
    import trimesh
    from PIL import Image

    yy, xx = np.mgrid[0:64, 0:64]
    pattern = np.stack([128 + 100 * np.sin(xx / 3.0), 128 + 90 * np.cos(yy / 5.0), 128 + 60 * np.sin((xx + yy) / 7.0)],
                       -1).astype(np.uint8)
    wood = trimesh.visual.material.PBRMaterial(name="wood", baseColorTexture=Image.fromarray(pattern))
    crate = trimesh.creation.box(extents=(0.8, 0.8, 0.8))
    crate.apply_translation([0.0, 0.4, 0.0])
    crate.visual = trimesh.visual.TextureVisuals(uv=(crate.vertices[:, [0, 2]] + crate.vertices[:, [1, 1]]),
                                                 material=wood)
    tiles = trimesh.visual.material.PBRMaterial(name="tiles", baseColorTexture=Image.fromarray(pattern[::-1, ::2]))
    floor = trimesh.creation.box(extents=(12.0, 0.02, 12.0))
    floor.apply_translation([0.0, -0.01, 0.0])
    floor.visual = trimesh.visual.TextureVisuals(uv=floor.vertices[:, [0, 2]] / 1.5, material=tiles)
    paint = trimesh.visual.material.PBRMaterial(name="red paint", baseColorFactor=(200, 20, 20, 255))
    block = trimesh.creation.box(extents=(0.5, 1.5, 0.5))
    block.visual = trimesh.visual.TextureVisuals(material=paint)
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    ball.visual = trimesh.visual.ColorVisuals(ball, vertex_colors=np.random.default_rng(0).integers(
        0, 256, (len(ball.vertices), 4), dtype=np.uint8))
    move = trimesh.transformations.translation_matrix
    turn = trimesh.transformations.rotation_matrix
    scene = trimesh.Scene()
    scene.add_geometry(floor, geom_name="floor")
    scene.add_geometry(crate, geom_name="crate", node_name="crate_a", transform=move([2.0, 0.0, -3.0]))
    scene.add_geometry(crate, geom_name="crate", node_name="crate_b", transform=move([-2.5, 0.0, -1.5])
                       @ turn(np.radians(30), [0, 1, 0]) @ trimesh.transformations.scale_matrix(1.5))
    scene.add_geometry(crate, geom_name="crate", node_name="crate_c",
                       transform=move([1.0, 0.3, 3.0]) @ turn(np.radians(20), [1, 0, 0]))
    scene.add_geometry(block, geom_name="block", transform=move([3.5, 0.75, 1.0]))
    scene.add_geometry(ball, geom_name="ball", transform=move([-1.5, 0.6, 2.5]))
    path = tmp_path_factory.mktemp("scene_textured_glb") / "crates.glb"
    path.write_bytes(scene.export(file_type="glb"))
    return path


# ---------------------------------------------------------------------------------------------------------
# Texture fixtures (prefix tex_): textured glb files with glTF samplers.
def _tex_patch_glb_json(data: bytes, edit) -> bytes:
    """A glb's bytes with its JSON chunk changed by ``edit(header_dict)`` (in place)."""
    import json
    import struct

    length = struct.unpack_from("<I", data, 12)[0]
    header = json.loads(data[20:20 + length])
    edit(header)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + data[20 + length:]
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def _tex_with_samplers(data: bytes, samplers: dict) -> bytes:
    """A glb's bytes with glTF sampler dicts (``{"magFilter": 9728, ...}``) given to the base colour textures of
    the materials named in ``samplers``."""
    def edit(header):
        header["samplers"] = list(samplers.values())
        for material in header["materials"]:
            if material.get("name") in samplers:
                texture = material["pbrMetallicRoughness"]["baseColorTexture"]["index"]
                header["textures"][texture]["sampler"] = list(samplers).index(material["name"])
    return _tex_patch_glb_json(data, edit)


def _tex_quad(name, width, height, uv_lo, uv_hi, texture):
    """A textured quad in its local xy plane, bottom edge centred on the origin."""
    import numpy as np
    import trimesh
    from PIL import Image

    vertices = np.array([[-width / 2, 0, 0], [width / 2, 0, 0], [width / 2, height, 0], [-width / 2, height, 0]])
    (u0, v0), (u1, v1) = uv_lo, uv_hi
    uv = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
    material = trimesh.visual.material.PBRMaterial(name=name, baseColorTexture=Image.fromarray(texture),
                                                   metallicFactor=0.0, roughnessFactor=1.0)
    return trimesh.Trimesh(vertices, [[0, 1, 2], [0, 2, 3]], process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))


@pytest.fixture
def tex_quad_glb(tmp_path):
    """Factory ``write(samplers, name="quad.glb") -> Path``: a glb of one 2 x 2 m textured quad, material
    "quad", whose texture gets the glTF sampler dict ``samplers["quad"]`` (none when absent)."""
    import numpy as np
    import trimesh

    def write(samplers, name="quad.glb"):
        texture = np.arange(16 * 16 * 3, dtype=np.uint8).reshape(16, 16, 3)
        scene = trimesh.Scene(_tex_quad("quad", 2.0, 2.0, (0, 0), (1, 1), texture))
        path = tmp_path / name
        path.write_bytes(_tex_with_samplers(scene.export(file_type="glb"), samplers))
        return path

    return write


TEX_SAMPLERS = {  # glTF samplers of the tex_transformed_glb materials (the floor has none)
    "wall": {"magFilter": 9728, "minFilter": 9985, "wrapS": 33648, "wrapT": 33071},
    "panel": {"magFilter": 9729, "minFilter": 9986},
}


@pytest.fixture(scope="session")
def tex_transformed_glb(tmp_path_factory):
    """A Y-up glb of three textured quads placed by node transforms (rotations, translations, a non-uniform
    scale), random-block textures, and glTF samplers: the wall (nearest magnification, levels picked
    nearest, u mirrored and v clamped over uv from -1.5 to 2.5), the tilted panel (nearest texels, levels
    blended); the floor has no sampler. Returns (path, {material name: its glTF sampler dict, {} for none})."""
    import numpy as np
    import trimesh

    rng = np.random.default_rng(5)

    def blocks(size, block):
        colours = rng.integers(20, 236, (size // block, size // block, 3)).astype(np.uint8)
        return np.repeat(np.repeat(colours, block, axis=0), block, axis=1)

    tf = trimesh.transformations
    scene = trimesh.Scene()
    scene.add_geometry(_tex_quad("floor", 16.0, 16.0, (0, 0), (16, 16), blocks(128, 8)), node_name="floor",
                       transform=tf.translation_matrix([1.0, 0.0, -6.0]) @ tf.rotation_matrix(0.4, [0, 1, 0])
                       @ tf.rotation_matrix(-np.pi / 2, [1, 0, 0]) @ tf.translation_matrix([0, -8.0, 0]))
    scene.add_geometry(_tex_quad("wall", 4.0, 2.5, (-1.5, -1.5), (2.5, 2.5), blocks(64, 4)), node_name="wall",
                       transform=tf.translation_matrix([-0.5, 0.0, -5.0]) @ tf.rotation_matrix(0.3, [0, 1, 0])
                       @ np.diag([1.5, 1.0, 1.0, 1.0]))
    scene.add_geometry(_tex_quad("panel", 3.0, 2.0, (0, 0), (6, 4), blocks(256, 4)), node_name="panel",
                       transform=tf.translation_matrix([3.0, 0.3, -3.0]) @ tf.rotation_matrix(-1.2, [0, 1, 0])
                       @ tf.rotation_matrix(-0.5, [1, 0, 0]))
    path = tmp_path_factory.mktemp("tex_glb") / "transformed.glb"
    path.write_bytes(_tex_with_samplers(scene.export(file_type="glb"), TEX_SAMPLERS))
    return path, {"floor": {}, **TEX_SAMPLERS}
