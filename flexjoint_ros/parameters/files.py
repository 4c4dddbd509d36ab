"""Parameters files (``ros__parameters`` YAML) read and checked before a node starts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters.configs import CONFIGS
from flexjoint_ros.parameters.schema import NODE_PARAMS

__all__ = ["MAX_PARAMS_FILE_BYTES", "load_params_file"]

#: A params file is a few kilobytes; anything this large is refused before parsing.
MAX_PARAMS_FILE_BYTES = 1 << 20


def _loader() -> Any:
    """PyYAML's SafeLoader that refuses aliases: an alias can expand a small file
    into gigabytes ("billion laughs"), and a params file has no use for one."""
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"aliases (*{event.anchor}) are not allowed in a params file", event.start_mark
                )
            return super().compose_node(parent, index)

    return NoAliasLoader


def load_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read and check a ``ros__parameters`` YAML file for the package's nodes.

    Returns ``{node: {parameter: value}}`` for the nodes the file names. Raises
    :class:`ConfigError` naming the file, the node, the key and the rule.
    """
    import yaml

    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_PARAMS_FILE_BYTES:
            msg = f"{path}: {size} bytes is too large for a parameters file (at most {MAX_PARAMS_FILE_BYTES})"
            raise ConfigError(msg)
        text = path.read_text()
    except FileNotFoundError:
        msg = f"{path}: no such parameters file"
        raise ConfigError(msg) from None
    except OSError as exc:
        msg = f"{path}: cannot read: {exc.strerror}"
        raise ConfigError(msg) from None
    try:
        doc = yaml.load(text, Loader=_loader())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        msg = f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}"
        raise ConfigError(msg) from None
    if not isinstance(doc, dict):
        msg = f"{path}: expected a mapping of node names to {{ros__parameters: ...}}, got {type(doc).__name__}"
        raise ConfigError(msg)
    out: dict[str, dict[str, Any]] = {}
    for node, body in doc.items():
        name = str(node).lstrip("/")
        if name not in NODE_PARAMS:
            msg = f"{path}: unknown node {node!r}; this package's nodes are {sorted(NODE_PARAMS)}"
            raise ConfigError(msg)
        if (
            not isinstance(body, dict)
            or set(body) != {"ros__parameters"}
            or not isinstance(body["ros__parameters"], dict)
        ):
            msg = f"{path}: {node}: expected exactly one key 'ros__parameters' holding a mapping"
            raise ConfigError(msg)
        values = body["ros__parameters"]
        try:
            CONFIGS[name].from_params(values)
        except ParameterError as exc:
            msg = f"{path}: {name}: {exc}"
            raise ConfigError(msg) from None
        out[name] = dict(values)
    return out
