"""dataforge: offline dataset building for vision-language navigation.

    import dataforge
    for episode in dataforge.read_episodes("r2r_ce", "data/R2R_VLNCE_v1-3_preprocessed", split="val_seen"):
        steps = dataforge.step_samples(episode)       # merged steps: pose, action labels, history indices
    summary = dataforge.build("recipes/demo.yaml")   # a whole dataset from a recipe
    rows = dataforge.open("build/demo")                # random access to its rows
    batches = dataforge.loader("build/demo", batch_size=16, shuffle=True)   # a torch DataLoader (needs torch)
"""
from importlib import import_module

DISTRIBUTION = "vln-dataforge"  # the name on the package index; "dataforge" there is an unrelated project

# Public names, imported on first use so that `import dataforge` stays light (no open3d, no pyarrow).
_EXPORTS = {
    "read_episodes": "trajectories", "Episode": "trajectories", "replay": "trajectories",
    "follow_reference_path": "trajectories",
    "step_samples": "steps", "StepSample": "steps",
    "merge": "actions", "future_labels": "actions",
    "history_indices": "history", "reasoning_indices": "history",
    "load_recipe": "recipe", "Recipe": "recipe", "ActionsConfig": "recipe",
    "build": "builder", "ablate": "ablate", "validate": "validate", "DatasetDescription": "description",
    "open": "reader", "Dataset": "reader", "loader": "torch_reader",
    "load_scene": "scenes", "create_renderer": "render",
}
__all__ = sorted(_EXPORTS) + ["__version__"]


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:  # running from a source tree that was not installed
        return "0.0.0+source"


def __getattr__(name):
    # The version is looked up on first use too: importlib.metadata takes a few hundred ms to import, and
    # `dataforge build` should be inside its Ctrl-C handling (cli.main) as soon as it starts.
    if name == "__version__":
        globals()["__version__"] = _installed_version()
        return globals()["__version__"]
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'dataforge' has no attribute {name!r}")
