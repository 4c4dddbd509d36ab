"""The parameter reference of ``docs/reference/parameters.md``, written from :mod:`.schema`.

``tools/docs_reference.py`` writes the file; ``test_docs`` fails when the checked-in page and
the schema disagree, as generate_parameter_library's generated docs do for C++ nodes.
"""

from __future__ import annotations

from flexjoint_ros.parameters.schema import NODE_PARAMS, ParamSpec, Value

__all__ = ["format_value", "markdown_cell", "parameters_markdown"]

#: What each node is, in the reference's own words (the schema says what each parameter is).
NODE_ROLES = {
    "plant": "the simulated joint and its encoders (executables `plant`, `loop`, `bench`)",
    "controller": "the reference model, the UDE and the sliding surface (executables `controller`, `loop`, `bench`)",
    "recorder": "the rosbag2 (MCAP) recorder (executables `recorder`, `bench`)",
    "live": "the Foxglove WebSocket view (`flexjoint run --live`, `live:=true`)",
    "hardware": "a Quanser HIL board in the plant's seat (executable `hardware`)",
}


def format_value(value: Value) -> str:
    """A value as it is written in a params file (floats with a decimal point, strings quoted)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = f"{value:.6g}"
        return text if any(c in text for c in ".e") else text + ".0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return f"'{value}'"
    return "[" + ", ".join(format_value(v) for v in value) + "]"


def markdown_cell(text: str) -> str:
    """Text a Markdown table cell holds as written: its pipes escaped, on one line."""
    return text.replace("|", "\\|").replace("\n", " ")


def _row(spec: ParamSpec) -> str:
    lo_hi = "" if spec.range is None else f"{format_value(spec.range[0])} to {format_value(spec.range[1])}"
    cells = (
        f"`{spec.name}`",
        spec.type_name,
        f"`{format_value(spec.default)}`",
        lo_hi,
        spec.unit,
        "read-only" if spec.read_only else "live",
        spec.description,
    )
    return "| " + " | ".join(markdown_cell(c) for c in cells) + " |"


def parameters_markdown() -> str:
    """The whole page: every node's parameters in the order the node declares them."""
    lines = [
        "<!-- Generated from flexjoint_ros/parameters/schema.py by `python tools/docs_reference.py`; "
        "test/test_docs.py fails when the two disagree. Edit the schema, not this page. -->",
        "",
        "# Parameters",
        "",
        "Every ROS parameter of every node: its type, its default (as a params file writes it), the range a",
        "value must lie in (a value outside it is refused by name, at start-up and by `ros2 param set`), its",
        "unit, and whether it may change while the node runs (**live**) or only at start-up (**read-only**).",
        "Ranges are inclusive. Some are narrowed further by the rate they run at; the error says so.",
        "The shipped values are in `config/flexjoint.yaml`.",
    ]
    for node, specs in NODE_PARAMS.items():
        lines += [
            "",
            f"## {node}",
            "",
            f"The `{node}` node: {NODE_ROLES[node]}.",
            "",
            "| name | type | default | range | unit | changes | description |",
            "|---|---|---|---|---|---|---|",
            *(_row(s) for s in specs),
        ]
    return "\n".join(lines) + "\n"
