"""Ablations: every variant from one base recipe, identical except for the ablated columns."""
import json

import numpy as np
import pyarrow.dataset as pads
import pytest
import yaml

from dataforge.ablate import ablate, load_ablation
from dataforge.depth import DepthEncoding, decode_rgb
from dataforge.errors import InputError
from dataforge.recipe import RecipeError
from dataforge.images import decode_image


def write_base(tmp_path, **overrides) -> str:
    recipe = {
        "inputs": {"format": "synthetic", "synthetic": {"seed": 3, "episodes": 2}},
        "camera": {"width": 32, "height": 32},
        "panorama": {"face_size": 32, "equirect_height": 32},
        "history": {"frames": 2},
        **overrides,
    }
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(recipe))
    return "base.yaml"


def write_spec(tmp_path, spec: dict):
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({"base": write_base(tmp_path), "output": "out", **spec}))
    return path


def table(out_dir, columns):
    return pads.dataset(out_dir / "data" / "steps", format="parquet").to_table(columns=columns).to_pylist()


@pytest.fixture(scope="module")
def depth_study(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("ablation")
    spec = write_spec(tmp_path, {"grid": {"depth.encoding": ["linear", "log"]},
                                 "variants": [{"name": "equirect", "set": {"panorama.format": "equirect"}}]})
    return ablate(spec, progress=False, previews=False)


def test_every_variant_is_a_dataset_that_names_its_variant(depth_study):
    names = [r.variant.name for r in depth_study.results]
    assert names == ["linear", "log", "equirect"]
    for result in depth_study.results:
        info = json.loads((result.out_dir / "meta" / "info.json").read_text())
        assert info["variant"]["name"] == result.variant.name
        assert info["variant"]["overrides"] == result.variant.overrides
        assert result.samples > 0
    # The two depth variants cast the same rays; the equirect one its own.
    assert depth_study.render_groups == 2


def test_variants_share_everything_but_the_ablated_columns(depth_study):
    linear, log, equirect = (r.out_dir for r in depth_study.results)
    shared = ["sample_id", "step", "position", "yaw", "actions_text", "history_steps", "rgb", "history"]
    assert table(linear, shared) == table(log, shared) == table(equirect, shared)
    assert table(linear, ["pano_rgb"]) == table(log, ["pano_rgb"])
    assert table(linear, ["pano_depth"]) != table(log, ["pano_depth"])
    assert table(linear, ["pano_rgb"]) != table(equirect, ["pano_rgb"])


def test_depth_variants_decode_back_to_the_same_metres(depth_study):
    decoded = {}
    for result in depth_study.results[:2]:
        info = json.loads((result.out_dir / "meta" / "info.json").read_text())
        encoding = DepthEncoding.from_dict(info["depth_encoding"])
        faces = table(result.out_dir, ["pano_depth"])[5]["pano_depth"]
        decoded[result.variant.name] = (np.stack([decode_rgb(decode_image(f["bytes"]), encoding) for f in faces]),
                                        encoding)
    (linear, lin_enc), (log, log_enc) = decoded["linear"], decoded["log"]
    inside = (linear > lin_enc.dmin) & (linear < lin_enc.dmax) & (log > 0)
    assert inside.mean() > 0.5
    # One quantisation step of either encoding, in metres, at that depth.
    step_linear = (lin_enc.dmax - lin_enc.dmin) / 255
    step_log = log * np.log(log_enc.dmax / log_enc.dmin) / 255
    assert np.all(np.abs(linear - log)[inside] <= (step_linear + step_log)[inside] * 1.01)


def test_report_lists_every_variant(depth_study):
    text = depth_study.markdown()
    for result in depth_study.results:
        assert f"| {result.variant.name} |" in text
    assert (depth_study.ablation.out_dir / "report.md").read_text() == text


def test_shipped_studies_load():
    for name, count in [("panorama_format", 2), ("depth_format", 6), ("method", 5)]:
        assert len(load_ablation(f"recipes/ablations/{name}.yaml").variants) == count


@pytest.mark.parametrize("spec, field, message", [
    ({"grid": {"depth.encoding": ["linear"]}, "varaints": []}, "varaints", "unknown key; did you mean 'variants'?"),
    ({"grid": {"depth.encoding": "log"}}, "grid.depth.encoding", "must be a non-empty list of values"),
    ({"grid": {}}, "grid", "must map dotted recipe keys to lists of values"),
    ({"grid": [["depth.encoding", "log"]]}, "grid", "expected a mapping or null, got a list"),
    ({}, "grid", "a spec needs a grid or a list of variants"),
    ({"variants": [{"name": "a", "set": {}}, {"name": "a", "set": {}}]}, "variants",
     "variant names must be unique: a"),
    ({"variants": [{"set": {}}]}, "variants[0].name", "required key is missing"),
    ({"variants": [{"name": "../up", "set": {}}]}, "variants[0].name", "must be a plain name"),
    ({"variants": [{"name": "a", "sets": {}}]}, "variants[0].sets", "unknown key; did you mean 'set'?"),
    ({"variants": [{"name": "a", "set": ["depth.encoding", "log"]}]}, "variants[0].set", "expected a mapping"),
    ({"variants": {"name": "a"}}, "variants", "expected a list or null, got a mapping"),
    ({"base": 3, "grid": {"depth.encoding": ["log"]}}, "base", "expected a path, got 3"),
])
def test_bad_specs_are_one_line_naming_the_spec_and_the_key(tmp_path, spec, field, message):
    with pytest.raises(RecipeError) as err:
        load_ablation(write_spec(tmp_path, spec))
    assert [(p.path, message in p.message) for p in err.value.problems] == [(field, True)], str(err.value)
    assert str(err.value) == f"{tmp_path / 'spec.yaml'}: {field}: {err.value.problems[0].message}"


def test_every_problem_of_a_spec_is_reported_at_once(tmp_path):
    with pytest.raises(RecipeError) as err:
        load_ablation(write_spec(tmp_path, {"nmae": "x", "grid": {"depth.encoding": []},
                                            "variants": [{"set": {}}, {"name": "b", "set": 1}]}))
    assert sorted(p.path for p in err.value.problems) == ["grid.depth.encoding", "nmae", "variants[0].name",
                                                          "variants[1].set"]
    assert "nmae: unknown key; did you mean 'name'?" in str(err.value)


def test_a_spec_with_a_duplicate_key_is_refused_like_a_recipe(tmp_path):
    write_base(tmp_path)
    spec = tmp_path / "spec.yaml"
    spec.write_text("base: base.yaml\ngrid: {depth.encoding: [log]}\ngrid: {depth.encoding: [linear]}\n")
    with pytest.raises(RecipeError, match=r"spec.yaml: line 3, column 1: invalid YAML: duplicate key 'grid'"):
        load_ablation(spec)


def test_spec_paths_resolve_against_its_folder_and_the_name_defaults_to_its_stem(tmp_path):
    write_base(tmp_path)
    (tmp_path / "studies").mkdir()
    spec = tmp_path / "studies" / "colours.yaml"
    spec.write_text("base: ../base.yaml\nvariants: [{name: jet, set: {depth.colormap: jet}}]\n")
    ablation = load_ablation(spec)
    assert ablation.name == "colours" and ablation.base.source == str(tmp_path / "base.yaml")
    assert ablation.out_dir == tmp_path / "studies" / "build" / "ablations" / "colours"
    assert ablation.variants[0].recipe.output.dir == ablation.out_dir / "jet"
    assert ablation.variants[0].recipe.depth.colormap == "jet"


def test_a_bad_override_is_reported_with_its_path(tmp_path):
    with pytest.raises(InputError, match="depth.dmin"):
        load_ablation(write_spec(tmp_path, {"grid": {"depth.dmin": [20.0]}}))


# ---------------------------------------------------------------- ablate keeps every promise of build

class FailingRenderer:
    """A backend whose scene turns out to be broken only when it renders, as a corrupt mesh would."""

    name = "failing"

    def __init__(self, scene):
        pass

    def render(self, views):
        raise InputError("scenes/house.glb", "mesh", "broken mesh")

    def close(self):
        pass


@pytest.fixture
def failing_renderer(monkeypatch):
    from dataforge import render

    monkeypatch.setattr(render._RENDERERS, "registered", {"failing": FailingRenderer})


def test_bad_input_found_while_rendering_removes_every_variant_folder(tmp_path, failing_renderer):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({
        "inputs": {"format": "synthetic", "synthetic": {"seed": 3, "episodes": 2}}, "renderer": {"name": "failing"},
        "camera": {"width": 32, "height": 32}, "panorama": {"face_size": 32}}))
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"base": "base.yaml", "grid": {"depth.encoding": ["linear", "log"]}}))
    with pytest.raises(InputError, match="broken mesh"):
        ablate(spec, progress=False, previews=False, out=tmp_path / "study")
    assert not (tmp_path / "study").exists()


def test_a_study_in_which_every_episode_failed_is_an_error(tmp_path, failing_renderer):
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({
        "inputs": {"format": "synthetic", "synthetic": {"seed": 3, "episodes": 2}}, "on_error": "skip",
        "renderer": {"name": "failing"}, "camera": {"width": 32, "height": 32}, "panorama": {"face_size": 32}}))
    spec = tmp_path / "spec.yaml"
    spec.write_text(yaml.safe_dump({"base": "base.yaml", "output": "study", "grid": {"depth.encoding": ["log"]}}))
    with pytest.raises(InputError, match="every episode failed; the first: scenes/house.glb: mesh: broken mesh"):
        ablate(spec, progress=False, previews=False)
    assert not (tmp_path / "study").exists()


def test_the_ray_address_reaches_the_executor(tmp_path, monkeypatch):
    from dataforge.executors import ray_cluster

    def connect(address, workers):
        raise InputError("", "address", f"no cluster at {address}")

    monkeypatch.setattr(ray_cluster, "connect", connect)
    spec = write_spec(tmp_path, {"grid": {"depth.encoding": ["log"]}})
    with pytest.raises(InputError, match="no cluster at 10.0.0.1:6379"):
        ablate(spec, executor="ray", address="10.0.0.1:6379", progress=False, previews=False)
    assert not (tmp_path / "out").exists()


def test_a_study_without_panoramas_previews_each_variant_s_contact_sheet(tmp_path, monkeypatch):
    from dataforge.preview import preview

    monkeypatch.setenv("DATAFORGE_CACHE", str(tmp_path / "cache"))
    (tmp_path / "base.yaml").write_text(yaml.safe_dump({  # as the trainer presets: no panorama
        "inputs": {"format": "synthetic", "synthetic": {"seed": 3, "episodes": 1}}, "camera": {"width": 32, "height": 32},
        "panorama": {"enabled": False}, "tasks": ["action"], "history": {"frames": 2},
        "rebalance": {"by": "first_action"}}))
    (tmp_path / "spec.yaml").write_text(yaml.safe_dump({"base": "base.yaml", "output": "out",
                                                        "grid": {"rebalance.method": ["duplicate", "subsample"]}}))
    study = ablate(tmp_path / "spec.yaml", progress=False)

    assert study.previews == {"duplicate": "previews/duplicate.png", "subsample": "previews/subsample.png"}
    for result in study.results:
        sheet = decode_image((tmp_path / "out" / study.previews[result.variant.name]).read_bytes())
        assert sheet.ndim == 3 and sheet.shape[2] == 3
        assert (tmp_path / "out" / study.previews[result.variant.name]).read_bytes() == \
            preview(result.out_dir, tmp_path / f"{result.variant.name}.png").read_bytes()
    assert "![](previews/subsample.png)" in (tmp_path / "out" / "report.md").read_text()
