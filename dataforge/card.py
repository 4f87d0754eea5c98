"""The dataset card (README.md) written next to the data, with the Hugging Face ``configs`` header so that
``datasets.load_dataset(<folder>)`` finds both tables."""
from __future__ import annotations

from .depth import NO_HIT_RGB, DepthEncoding
from .description import DEFAULT_TABLE, INFO, DatasetDescription


def dataset_card(description: DatasetDescription) -> str:
    """Markdown card for a built dataset, from its description."""
    d = description
    counts, panorama, conventions = d.counts, d.panorama, d.conventions
    tables = {name: d.tables[name] for name in d.table_names}
    lines = ["---", "configs:"]
    for name, table in tables.items():
        lines += [f"- config_name: {name}"] + (["  default: true"] if name == DEFAULT_TABLE else []) + ["  data_files:"]
        for split, path in table.data_files.items():
            lines += [f"  - split: {split}", f"    path: {path}"]
    lines += [
        "tags:",
        "- vision-language-navigation",
        "- dataforge",
        "---",
        "",
        f"# {d.name}",
        "",
        f"Built by dataforge {d.dataforge_version} from a recipe with hash `{d.recipe_hash[:16]}`; "
        f"content hash `{d.content_hash[:16]}`.",
        "",
        f"- step rows: {counts.steps}, instruction-reasoning rows: {counts.reasoning}, "
        f"episodes: {counts.episodes}, shards: {counts.shards}",
        f"- panorama: {panorama.format} ({', '.join(panorama.faces)}); depth: {panorama.depth}",
        f"- depth encoding: {_depth_text(d.depth_encoding)}",
        f"- conventions: {conventions.frame}; quaternions {conventions.quaternion}",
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
        f"table = ds.dataset(\"<this folder>/{tables['steps'].path.rsplit('/', 1)[0]}\").to_table(",
        "    columns=[\"sample_id\", \"rgb\", \"actions_text\"], filter=ds.field(\"episode_id\") == \"1\")",
        "```",
        "",
        "## Tasks",
        "",
        "| task | inputs | target |",
        "| --- | --- | --- |",
    ]
    for name, task in d.tasks.items():
        lines.append(f"| {name} | {', '.join(task.inputs)} | {task.target} |")
    for name, table in tables.items():
        lines += ["", f"## Columns of `{name}`", "", "| column | type | description |", "| --- | --- | --- |"]
        for column, feature in table.features.items():
            lines.append(f"| {column} | `{feature.dtype}` | {feature.description} |")
    return "\n".join(lines) + "\n"


def _depth_text(encoding: DepthEncoding) -> str:
    """One line on how depth colours map to metres (the palette itself is in meta/info.json)."""
    return (f"`{encoding.mode}` from {encoding.dmin:g} m to {encoding.dmax:g} m through the "
            f"`{encoding.colormap}` palette ({encoding.levels} colours, listed in {INFO} "
            f"`depth_encoding`); black {NO_HIT_RGB} = no hit")
