"""A renderer plugin installed as its own package is found by entry point and builds a dataset."""
import json
import shutil
import subprocess
import sys
from collections import Counter
from importlib import metadata
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest

from dataforge.builder import build
from dataforge.images import decode_image
from dataforge.recipe import load_recipe
from dataforge.render import ENTRY_POINT_GROUP, RayCaster, Renderer, available_renderers, create_renderer
from dataforge.scenes import get_scene

REPO = Path(__file__).resolve().parents[1]
FLOOR, CEILING = (128, 255, 128), (128, 0, 128)  # normals +Y and -Y as (n + 1) / 2 * 255


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory):
    """The plugin pip-installed into a folder of its own (built from a copy, so the source stays clean)."""
    root = tmp_path_factory.mktemp("plugin")
    source = shutil.copytree(REPO / "examples" / "plugin_renderer", root / "source")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--disable-pip-version-check",
                    "--target", str(root / "site"), str(source)], check=True, capture_output=True)
    return root / "site"


@pytest.fixture
def with_plugin(plugin_site, monkeypatch):
    monkeypatch.syspath_prepend(str(plugin_site))
    yield
    sys.modules.pop("dataforge_normals", None)


def most_common(pixels):
    return Counter(map(tuple, pixels.reshape(-1, 3).tolist())).most_common(1)[0][0]


@pytest.mark.slow
def test_plugin_is_discovered_by_its_entry_point(with_plugin, scene_demo):
    (entry_point,) = [ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP) if ep.name == "normals"]
    assert entry_point.value == "dataforge_normals:NormalsRenderer"
    assert "normals" in available_renderers()
    scenes_root, _ = scene_demo
    renderer = create_renderer("normals", get_scene(scenes_root / "demo/house_0/house_0.glb"), threads=1)
    assert isinstance(renderer, Renderer) and isinstance(renderer, RayCaster)
    renderer.close()


@pytest.mark.slow
def test_plugin_builds_a_dataset_that_reads_back(with_plugin, eco_cubemap, eco_small, eco_cache, tmp_path,
                                                  monkeypatch):
    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))
    recipe = load_recipe(REPO / "recipes" / "demo.yaml").with_overrides(
        out=tmp_path / "normals", overrides={**eco_small, "renderer.name": "normals", "images.codec": "png"})
    summary = build(recipe, progress=False)
    info = json.loads((summary.out_dir / "meta" / "info.json").read_text())
    assert info["recipe"]["renderer"]["name"] == "normals"

    columns = ["sample_id", "pano_rgb", "pano_depth"]
    ours = ds.dataset(summary.out_dir / "data" / "steps").to_table(columns=columns).to_pylist()
    reference = ds.dataset(eco_cubemap / "data" / "steps").to_table(columns=columns).to_pylist()
    assert [r["sample_id"] for r in ours] == [r["sample_id"] for r in reference]
    for row in ours[::10]:
        faces = np.stack([decode_image(face["bytes"]) for face in row["pano_rgb"]])
        assert most_common(faces[:, -3:]) == FLOOR and most_common(faces[:, :3]) == CEILING
    # same geometry, same rays: the depth images match the built-in raycast renderer's (identically, today)
    same = [np.mean(decode_image(a["bytes"]) == decode_image(b["bytes"]))
            for row, ref in zip(ours, reference) for a, b in zip(row["pano_depth"], ref["pano_depth"])]
    assert min(same) > 0.99
