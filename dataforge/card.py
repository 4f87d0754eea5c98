"""The dataset card (README.md) written next to the data, with the Hugging Face ``configs`` header so that
``datasets.load_dataset(<folder>)`` finds both tables."""
from __future__ import annotations


def dataset_card(info: dict) -> str:
    """Markdown card for a built dataset, from its meta/info.json content."""
    tables = info["tables"]
    lines = [
        "---",
        "configs:",
        "- config_name: steps",
        "  default: true",
        "  data_files:",
        "  - split: train",
        f"    path: {tables['steps']['path']}",
        "- config_name: reasoning",
        "  data_files:",
        "  - split: train",
        f"    path: {tables['reasoning']['path']}",
        "tags:",
        "- vision-language-navigation",
        "- dataforge",
        "---",
        "",
        f"# {info['name']}",
        "",
        f"Built by dataforge {info['dataforge_version']} from a recipe with hash `{info['recipe_hash'][:16]}`; "
        f"content hash `{info['content_hash'][:16]}`.",
        "",
        f"- step rows: {info['counts']['steps']}, instruction-reasoning rows: {info['counts']['reasoning']}, "
        f"episodes: {info['counts']['episodes']}, shards: {info['counts']['shards']}",
        f"- panorama: {info['panorama']['format']} ({', '.join(info['panorama']['faces'])}); "
        f"depth: {info['panorama']['depth']}",
        f"- depth encoding: {_depth_text(info['depth_encoding'])}",
        f"- conventions: {info['conventions']['frame']}; quaternions {info['conventions']['quaternion']}",
        "",
        "Every row of both tables is in the Hugging Face split `train`; the episodes' own split is the `split` "
        "column.",
        "",
        "```python",
        "from datasets import load_dataset",
        "steps = load_dataset(\"<this folder>\", \"steps\", split=\"train\")        # images decode to PIL",
        "reasoning = load_dataset(\"<this folder>\", \"reasoning\", split=\"train\")",
        "",
        "import pyarrow.dataset as ds",
        f"table = ds.dataset(\"<this folder>/{tables['steps']['path'].rsplit('/', 1)[0]}\").to_table(",
        "    columns=[\"sample_id\", \"rgb\", \"actions_text\"], filter=ds.field(\"episode_id\") == \"1\")",
        "```",
        "",
        "## Tasks",
        "",
        "| task | inputs | target |",
        "| --- | --- | --- |",
    ]
    for name, task in info["tasks"].items():
        lines.append(f"| {name} | {', '.join(task['inputs'])} | {task['target']} |")
    for table in ("steps", "reasoning"):
        lines += ["", f"## Columns of `{table}`", "", "| column | type | description |", "| --- | --- | --- |"]
        for column, feature in tables[table]["features"].items():
            lines.append(f"| {column} | `{feature['dtype']}` | {feature['description']} |")
    return "\n".join(lines) + "\n"


def _depth_text(encoding: dict) -> str:
    """One line on how depth colours map to metres (the palette itself is in meta/info.json)."""
    return (f"`{encoding['mode']}` from {encoding['dmin']:g} m to {encoding['dmax']:g} m through the "
            f"`{encoding['colormap']}` palette ({len(encoding['palette'])} colours, listed in meta/info.json "
            f"`depth_encoding`); black {tuple(encoding['no_hit_rgb'])} = no hit")
