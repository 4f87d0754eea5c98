"""The YAML recipe: one file describes a whole dataset; it loads into frozen, validated dataclasses.

    recipe = load_recipe("recipes/demo.yaml")
    recipe.camera.hfov_deg, recipe.depth.encoding, recipe.output.dir   # every default filled in
    recipe.to_dict()                                                    # JSON-able, for meta/info.json
    recipe_hash(recipe)                                                 # sha256 hex of what changes content

Three modules: ``settings`` (the machinery: ``setting``, ``Section``, the generic validator, dotted overrides),
``sections`` (the recipe's sections and ``Recipe``: each setting's default, bound and key path declared once)
and ``loading`` (YAML files). Validation is generic: it walks the dataclass field types and the few rules each
field carries (see ``setting``), and reports every problem at once in a ``RecipeError``, one
``<file>: <dotted.path>: <message>`` line each. Paths in a recipe are relative to the recipe's folder; ``~`` is
expanded. Other files use the same machinery: ``read_yaml`` and ``section_from_dict`` (ablation specs,
``ablate.AblationSpec``).

Why not pydantic (measured with pydantic 2.13.4 on a faithful prototype of this schema: extra="forbid", strict
types, the same rules): it takes 365 code lines against this package's 485 for the schema and the validator
(loading, overrides and the hash are shared; it would still need about 25 more for the overrides' key check
and the hash's content flags), but 99 of them turn pydantic's errors back into these messages (error-type
table, every bound of a field, union members merged, "did you mean", rule errors located below the field) and
depend on pydantic's error types and location tags. On the 84 bad recipes of tests/test_recipe.py and
tests/test_bad_input.py it gives the same key paths for 83 and the same text for 73 (the others say "got 0"
for "got 0.0", "a list" for "a list or null"); the one it misses is a cross-field rule (depth.dmin < dmax)
that pydantic skips when another key of the same section is bad, so not every problem is reported at once.
Importing it takes 441 ms of CPU against 229 ms (median of 5 fresh interpreters, dataforge's package and
PyYAML included in both), and it adds a compiled dependency. So the in-house validator stays.
"""
from .loading import MAX_YAML_DEPTH, MAX_YAML_VALUES, load_recipe, read_yaml, set_options
from .sections import *  # noqa: F401,F403 (the sections, Recipe and the recipe's constants)
from .sections import __all__ as _section_names
from .settings import (PLAIN_NAME, ByteSize, CustomReader, JSONMapping, Location, PathValue, Problem, RecipeError,
                       Section, is_uri, parse_size, section_from_dict, setting, uri_problem)

__all__ = ["MAX_YAML_DEPTH", "MAX_YAML_VALUES", "load_recipe", "read_yaml", "set_options", *_section_names,
           "PLAIN_NAME", "ByteSize", "CustomReader", "JSONMapping", "Location", "PathValue", "Problem",
           "RecipeError", "Section", "is_uri", "parse_size", "section_from_dict", "setting", "uri_problem"]
