"""The command line's own options: ``--set KEY=VALUE`` on the commands that build, and plain-text help."""
import json

import pytest

from build_helpers import demo_cache, run_cli, small_recipe  # noqa: F401
from dataforge.cli import main
from dataforge.recipe import load_recipe, recipe_hash


def test_the_help_is_plain_text_without_restructuredtext_markup(capsys):
    for command in ([], ["build"], ["ablate"], ["validate"], ["inspect"], ["export"], ["preview"]):
        with pytest.raises(SystemExit) as exited:
            main([*command, "--help"])
        assert exited.value.code == 0
        help_text = capsys.readouterr().out
        assert "``" not in help_text and help_text.startswith("usage: dataforge")


def test_set_changes_the_build_as_the_recipe_file_would_and_its_hash(tmp_path, capsys):
    for folder in ("given", "edited"):
        (tmp_path / folder).mkdir()
    recipe = small_recipe(tmp_path / "given", {"inputs.limit": 1})
    edited = small_recipe(tmp_path / "edited", {"inputs.limit": 1, "camera.width": 40, "depth.encoding": "log",
                                                 "inputs.synthetic.episodes": 3})
    code, err, _ = run_cli(capsys, "build", recipe, "-q", "--set", "camera.width=40", "--set", "depth.encoding=log",
                           "--set", "inputs.synthetic.episodes=5", "--set", "inputs.synthetic.episodes=3")
    assert code == 0, err
    manifest = json.loads((tmp_path / "given" / "out" / "meta" / "manifest.json").read_text())
    assert manifest["recipe_hash"] == recipe_hash(load_recipe(edited)) != recipe_hash(load_recipe(recipe))
    info = json.loads((tmp_path / "given" / "out" / "meta" / "info.json").read_text())
    assert info["recipe"]["camera"]["width"] == 40 and info["recipe"]["depth"]["encoding"] == "log"


@pytest.mark.parametrize("option, field, message", [
    ("camera.width", "--set camera.width", "expected KEY=VALUE"),
    ("=640", "--set =640", "expected KEY=VALUE"),
    ("camera.width=[1", "--set camera.width", "invalid YAML"),
    ("inputs.role=*", "--set inputs.role", "quote a string that YAML reads otherwise: inputs.role=\"'*'\""),
    ("camera.widht=640", "camera.widht", "unknown key"),
    ("camera.width=0", "camera.width", ">= 8"),
    ("camera.width=wide", "camera.width", "expected"),
])
def test_a_bad_set_option_is_one_line_naming_the_recipe_and_the_key_and_builds_nothing(tmp_path, capsys, option,
                                                                                        field, message):
    recipe = small_recipe(tmp_path)
    code, err, _ = run_cli(capsys, "build", recipe, "--set", option)
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"dataforge: error: {recipe}: {field}: ") and message in err[0], err
    assert not (tmp_path / "out").exists()


def test_ablate_takes_set_for_every_variant_but_not_for_a_key_the_variants_vary(tmp_path, capsys):
    base = small_recipe(tmp_path)
    spec = tmp_path / "study.yaml"
    spec.write_text(f"base: {base}\noutput: {tmp_path / 'study'}\ngrid:\n  depth.encoding: [linear, log]\n")
    code, err, _ = run_cli(capsys, "ablate", spec, "--set", "depth.encoding=inverse")
    assert code == 2 and err == [f"dataforge: error: {spec}: --set depth.encoding: the study's variants set this "
                                 "key; leave it to them"]
    from dataforge.ablate import load_ablation
    ablation = load_ablation(spec, overrides={"camera.width": 40})
    assert [v.recipe.camera.width for v in ablation.variants] == [40, 40]
    assert [v.recipe.depth.encoding for v in ablation.variants] == ["linear", "log"]


def test_set_takes_vln_ces_quoted_wildcard_and_yaml_lists(tmp_path):
    from dataforge.recipe import set_options

    assert set_options(["inputs.role='*'", "inputs.languages=[en-US, hi-IN]", "depth.dmin=1e-1", "camera.width="],
                       "recipe.yaml") == {"inputs.role": "*", "inputs.languages": ["en-US", "hi-IN"],
                                          "depth.dmin": 0.1, "camera.width": None}
