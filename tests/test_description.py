"""``DatasetDescription``: the typed meta/info.json that the writer produces and every reader consumes."""
import copy
import json
from importlib import metadata
from pathlib import Path

import pytest

from dataforge.description import BYTE_MAKING_DISTRIBUTIONS, DatasetDescription
from dataforge.errors import InputError
from dataforge.panorama import FACE_NAMES
from dataforge.recipe import load_recipe

DEMO = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
COUNTS = {"shards": 2, "episodes": 3, "steps": 41, "reasoning": 3}


def demo_description(overrides=None, **extra) -> DatasetDescription:
    recipe = load_recipe(DEMO).with_overrides(overrides=overrides or {})
    return DatasetDescription.for_build(recipe, COUNTS, "c" * 64, "r" * 64, **extra)


def as_written(description: DatasetDescription) -> dict:
    """The description as a reader finds it in meta/info.json (key-sorted JSON)."""
    return json.loads(json.dumps(description.to_dict(), sort_keys=True))


def test_a_build_description_round_trips_through_its_json():
    variant = {"ablation": "depth", "name": "log", "overrides": {"depth.encoding": "log"}}
    recovery = {"config": {"enabled": True, "beta": 0.3}, "counts": {"kept": 4, "dropped": {"stuck": 1}}}
    for description in (demo_description(), demo_description(variant=variant, recovery=recovery),
                        demo_description({"panorama.format": "equirect"}),
                        demo_description({"panorama.enabled": False, "tasks": ["action"]})):
        read_back = DatasetDescription.from_dict(as_written(description))
        assert read_back == description
        assert read_back.to_dict() == description.to_dict()


def test_a_build_records_the_versions_of_the_libraries_that_make_its_bytes():
    libraries = demo_description().libraries
    for name in ("numpy", "pillow", "pyarrow", "trimesh"):
        assert libraries[name] == metadata.version(name)
    assert set(libraries) <= set(BYTE_MAKING_DISTRIBUTIONS)
    older = as_written(demo_description())
    del older["libraries"]  # written before versions were recorded
    assert DatasetDescription.from_dict(older).libraries == {}


def test_image_columns_and_faces_are_derived_from_the_declarations():
    cubemap = demo_description()
    steps = cubemap.tables["steps"]
    assert steps.image_columns[:2] == ("rgb", "history")
    assert cubemap.panorama.columns == ("pano_rgb", "pano_depth", "next_pano_rgb", "next_pano_depth")
    assert set(cubemap.panorama.columns) <= set(steps.image_columns)
    assert steps.features["rgb"].is_image and steps.features["history"].is_image_list
    assert not steps.features["history_steps"].is_image_list
    assert cubemap.tables["reasoning"].image_columns == ("frames",)
    assert cubemap.panorama.faces == FACE_NAMES and cubemap.panorama.enabled

    with_mm = demo_description({"depth.raw_mm": True})
    assert with_mm.panorama.columns[-2:] == ("pano_depth_mm", "next_pano_depth_mm")
    equirect = demo_description({"panorama.format": "equirect"}).panorama
    assert (equirect.faces, equirect.depth) == (("equirect",), "euclidean range along each pixel's ray")
    mono = demo_description({"panorama.enabled": False, "tasks": ["action"]})
    assert not mono.panorama.enabled and mono.tables["steps"].image_columns == ("rgb", "history")
    assert list(mono.tasks) == ["action"] and mono.tasks["action"].inputs == ("history", "rgb")


def test_write_then_read_gives_the_same_description_and_the_documented_json(tmp_path):
    description = demo_description()
    description.write(tmp_path)
    assert DatasetDescription.read(tmp_path) == description
    assert (tmp_path / "meta" / "info.json").read_text() == \
        json.dumps(description.to_dict(), indent=2, sort_keys=True) + "\n"
    assert [p.name for p in (tmp_path / "meta").iterdir()] == ["info.json"]  # no temporary file left


def _without(data, key):
    del data[key]


@pytest.mark.parametrize("damage, field, message", [
    (lambda d: _without(d, "counts"), "counts", "missing"),
    (lambda d: d["counts"].update(steps="41"), "counts.steps", "expected an integer, got a string"),
    (lambda d: d["counts"].update(steps=True), "counts.steps", "expected an integer, got a boolean"),
    (lambda d: _without(d["tables"]["steps"]["features"]["rgb"], "dtype"), "tables.steps.features.rgb.dtype",
     "missing"),
    (lambda d: d["tables"]["steps"].update(features=[]), "tables.steps.features", "expected an object, got a list"),
    (lambda d: d["tasks"]["action"].update(target="flying"), "tasks.action",
     "no column 'flying' in table 'steps'"),
    (lambda d: d["tasks"]["instruction_reasoning"].update(table="frames"), "tasks.instruction_reasoning.table",
     "no table 'frames'"),
    (lambda d: d["panorama"]["faces"].append(4), "panorama.faces[4]", "expected a string, got an integer"),
    (lambda d: d["panorama"].update(columns=["history_steps"]), "panorama.columns",
     "'history_steps' is not an image-list column of table 'steps'"),
    (lambda d: _without(d["depth_encoding"], "mode"), "depth_encoding.mode", "missing"),
    (lambda d: d["depth_encoding"].update(dmin=20.0), "depth_encoding",
     "depth range needs 0 <= dmin < dmax (finite metres), got dmin=20.0, dmax=10.0"),
    (lambda d: d.update(colour="red"), "colour", "unknown key (written by a newer dataforge?)"),
    (lambda d: d["conventions"].update(handedness="right"), "conventions.handedness",
     "unknown key (written by a newer dataforge?)"),
    (lambda d: d["libraries"].update(numpy=2), "libraries.numpy", "expected a string, got an integer"),
])
def test_a_malformed_info_json_names_the_file_and_the_key(damage, field, message):
    data = as_written(demo_description())
    damage(data)
    with pytest.raises(InputError) as err:
        DatasetDescription.from_dict(data)
    assert (err.value.file, err.value.field, err.value.message) == ("meta/info.json", field, message)


def test_reading_a_folder_names_its_info_json(tmp_path):
    with pytest.raises(InputError) as err:
        DatasetDescription.read(tmp_path)
    assert str(err.value) == f"{tmp_path / 'meta' / 'info.json'}: missing: the folder is not a finished dataforge build"
    data = as_written(demo_description())
    data["tables"]["steps"]["path"] = 7
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps(data))
    with pytest.raises(InputError) as err:
        DatasetDescription.read(tmp_path)
    assert str(err.value) == f"{tmp_path / 'meta' / 'info.json'}: tables.steps.path: expected a string, got an integer"
    with pytest.raises(InputError, match=r"meta/info.json: expected an object, got a list"):
        DatasetDescription.from_dict([copy.deepcopy(data)])
