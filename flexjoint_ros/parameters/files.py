"""Parameters files (``ros__parameters`` YAML) read as rcl reads them, and checked before a node starts.

rcl applies to a node every entry whose key matches the node's fully
qualified name -- ``/**`` (any), ``/*`` (one name), ``/**/controller``,
``/lab/controller``, ``controller`` (= ``/controller``), and nested
namespaces (``lab: {controller: ...}``) -- in file order, a later entry over
an earlier one, a later file over an earlier one (measured on rclpy 7.1.6;
``test_params.py`` pins it). :func:`resolve` does the same, so that what the
package checks is what rclpy will apply; entries for other nodes are left
alone (one file for a whole lab is normal).

Checks, in the package's words and naming the file and key:

* in an entry that names the node (its last name is the node's), a parameter
  the node does not have is refused, naming the closest one it has;
* in a wildcard entry (``/**``, ``/*``, ``/lab/**``) a parameter of another
  of the package's nodes, or of ROS itself, is left alone; one that is close
  to a parameter of this node is a typo and refused; anything else belongs
  to somebody else's node and is left alone;
* parameters every rclpy node has (``use_sim_time``,
  ``start_type_description_service``, ``qos_overrides.*``: what
  ``ros2 param dump`` writes) are accepted;
* hostile files: more than 1 MiB, aliases, nesting deeper than
  :data:`MAX_DEPTH` are refused before they can expand or recurse.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flexjoint_ros.core.validate import closest
from flexjoint_ros.errors import ConfigError, ParameterError
from flexjoint_ros.parameters.configs import CONFIGS, is_ros_own
from flexjoint_ros.parameters.schema import NODE_PARAMS

__all__ = [
    "MAX_DEPTH",
    "MAX_PARAMS_FILE_BYTES",
    "Entry",
    "check_ros_args",
    "closest",
    "is_ros_own",
    "join_name",
    "key_matches",
    "load_params_file",
    "namespace_prefix",
    "node_values",
    "read_params_file",
    "read_yaml_file",
    "resolve",
    "unknown_for",
]

#: A params file is a few kilobytes; anything this large is refused before parsing.
MAX_PARAMS_FILE_BYTES = 1 << 20
#: Deeper nesting than any params file needs (PyYAML's composer recurses per level).
MAX_DEPTH = 32


@dataclass(frozen=True, slots=True)
class Entry:
    """One ``<key>: {ros__parameters: ...}`` of a file, its parameters flattened to dotted names."""

    path: Path
    key: str
    """The node key as written, made absolute (``controller`` -> ``/controller``)."""
    values: dict[str, Any]

    @property
    def wildcard(self) -> bool:
        """Its last name is ``*`` or ``**``: it addresses nodes by pattern, not by name."""
        return self.key.rsplit("/", 1)[-1] in ("*", "**")


def _loader() -> Any:
    """PyYAML's SafeLoader that refuses aliases (an alias can expand a small file into
    gigabytes: "billion laughs") and nesting deeper than MAX_DEPTH (the composer
    recurses once per level: 100 000 brackets blow Python's stack)."""
    import yaml

    class SafeParamsLoader(yaml.SafeLoader):
        depth = 0

        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"aliases (*{event.anchor}) are not allowed in a params file", event.start_mark
                )
            self.depth += 1
            try:
                if self.depth > MAX_DEPTH:
                    raise yaml.composer.ComposerError(
                        None, None, f"nesting deeper than {MAX_DEPTH} levels", self.peek_event().start_mark
                    )
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    return SafeParamsLoader


def _flatten(values: Mapping[Any, Any], prefix: str = "") -> dict[str, Any]:
    """Nested parameter namespaces as rcl names them: ``a: {b: 1}`` -> ``a.b``."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        full = f"{prefix}{name}"
        if isinstance(value, dict):
            out.update(_flatten(value, full + "."))
        else:
            out[full] = value
    return out


def _entries(path: Path, doc: Mapping[Any, Any], prefix: str = "") -> list[Entry]:
    out: list[Entry] = []
    for key, body in doc.items():
        name = f"{prefix}/{str(key).strip('/')}"
        if not isinstance(body, dict) or not body:
            msg = f"{path}: {name}: expected a mapping holding 'ros__parameters' (or a node under a namespace)"
            raise ConfigError(msg)
        if "ros__parameters" in body:
            extra = sorted(str(k) for k in body if k != "ros__parameters")
            if extra or not isinstance(body["ros__parameters"], dict):
                msg = f"{path}: {name}: expected exactly one key 'ros__parameters' holding a mapping" + (
                    f" (also found {extra})" if extra else ""
                )
                raise ConfigError(msg)
            out.append(Entry(path, name, _flatten(body["ros__parameters"])))
        else:
            out += _entries(path, body, name)  # a namespace: its nodes below
    return out


def read_yaml_file(path: str | Path, *, what: str = "parameters file") -> Any:
    """A small YAML file parsed safely (no aliases, at most MAX_DEPTH levels, at most
    MAX_PARAMS_FILE_BYTES); ConfigError names the file and the fault."""
    import yaml

    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_PARAMS_FILE_BYTES:
            msg = f"{path}: {size} bytes is too large for a {what} (at most {MAX_PARAMS_FILE_BYTES})"
            raise ConfigError(msg)
        text = path.read_text()
    except FileNotFoundError:
        msg = f"{path}: no such {what}"
        raise ConfigError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}"
        raise ConfigError(msg) from None
    try:
        return yaml.load(text, Loader=_loader())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        msg = f"{path}: not valid YAML{where}: {getattr(exc, 'problem', exc)}"
        raise ConfigError(msg) from None


def read_params_file(path: str | Path) -> list[Entry]:
    """Every entry of a ``ros__parameters`` file, in file order. ConfigError names the file and the fault."""
    path = Path(path)
    doc = read_yaml_file(path)
    if not isinstance(doc, dict):
        msg = f"{path}: expected a mapping of node names to {{ros__parameters: ...}}, got {type(doc).__name__}"
        raise ConfigError(msg)
    return _entries(path, doc)


def key_matches(key: str, fqn: str) -> bool:
    """Does the node key ``key`` (absolute) address the node ``fqn``, as rcl matches it?"""
    parts = []
    for token in key.strip("/").split("/"):
        if token == "**":
            parts.append("(/[^/]+)*")
        elif token == "*":
            parts.append("/[^/]+")
        else:
            parts.append("/" + re.escape(token))
    return re.fullmatch("".join(parts), fqn) is not None


def resolve(entries: Sequence[Entry], fqn: str) -> dict[str, tuple[Any, Entry]]:
    """``{parameter: (value, the entry it came from)}`` for the node ``fqn``: later entries win."""
    out: dict[str, tuple[Any, Entry]] = {}
    for e in entries:
        if key_matches(e.key, fqn):
            for name, value in e.values.items():
                out[name] = (value, e)
    return out


def unknown_for(node: str, names: Iterable[str], *, strict: bool) -> tuple[list[str], list[str]]:
    """(refused with their reasons, left alone) among ``names`` that ``node`` does not have.

    ``strict`` (an entry naming the node, or ``-p``): every unknown name is
    refused. Otherwise (a wildcard entry): only a near miss of one of this
    node's names (a typo); another package node's or ROS's own, or a name
    close to none of ours (somebody else's node), is left alone.
    """
    known = {s.name for s in NODE_PARAMS[node]}
    others = {s.name for n, specs in NODE_PARAMS.items() if n != node for s in specs}
    refused, ignored = [], []
    for name in names:
        if name in known or is_ros_own(name):
            continue
        near = closest(name, known)
        hint = f" (did you mean {near!r}?)" if near else ""
        if strict:
            theirs = sorted(n for n, specs in NODE_PARAMS.items() if n != node and any(s.name == name for s in specs))
            hint = f" (a parameter of the {theirs[0]})" if theirs else hint
            refused.append(f"unknown parameter {name!r}{hint}")
        elif name not in others and near is not None:
            refused.append(f"unknown parameter {name!r}{hint}")
        else:
            ignored.append(name)
    return refused, ignored


def _unknown_node_entries(entries: Sequence[Entry]) -> None:
    """A key whose last name is a near miss of one of this package's nodes is a typo (``contoller``);
    a longer name that holds one (``arm_controller``, ``controller_manager``) is another node's, left alone."""
    for e in entries:
        last = e.key.rsplit("/", 1)[-1]
        if e.wildcard or last in NODE_PARAMS:
            continue
        near = closest(last, NODE_PARAMS, cutoff=0.8)
        if near is not None and near not in last and abs(len(near) - len(last)) <= 2:
            msg = (
                f"{e.path}: unknown node {last!r} (did you mean {near!r}?); this package's nodes are "
                f"{sorted(NODE_PARAMS)}"
            )
            raise ConfigError(msg)


def node_values(entries: Sequence[Entry], node: str, fqn: str) -> dict[str, Any]:
    """The values of ``node`` (one of the package's, named ``fqn``) from ``entries``, checked by its validator.

    Returns only what the node takes (its own parameters and ROS's); raises
    ConfigError naming the file, the key and the rule.
    """
    resolved = resolve(entries, fqn)
    known = {s.name for s in NODE_PARAMS[node]}
    for e in {id(e): e for _, e in resolved.values()}.values():
        refused, _ = unknown_for(node, e.values, strict=not e.wildcard)
        if refused:
            msg = f"{e.path}: {e.key}: {node}: {'; '.join(refused)}; known: {sorted(known)}"
            raise ConfigError(msg)
    values = {n: v for n, (v, _) in resolved.items() if n in known or is_ros_own(n)}
    try:
        CONFIGS[node].from_params(values)
    except ParameterError as exc:
        files = sorted({str(e.path) for _, e in resolved.values()})
        msg = f"{', '.join(files)}: {node}: {exc}"
        raise ConfigError(msg) from None
    return values


def load_params_file(
    path: str | Path, *, namespace: str = "/", nodes: Sequence[str] = tuple(NODE_PARAMS)
) -> dict[str, dict[str, Any]]:
    """Read and check a parameters file for the package's ``nodes`` in ``namespace``.

    Returns ``{node: {parameter: value}}`` for the nodes that some entry
    addresses. Raises :class:`ConfigError` naming the file, the key and the rule.
    """
    entries = read_params_file(path)
    _unknown_node_entries(entries)
    out: dict[str, dict[str, Any]] = {}
    for node in nodes:
        fqn = join_name(namespace, node)
        if any(key_matches(e.key, fqn) for e in entries):
            out[node] = node_values(entries, node, fqn)
    return out


def join_name(namespace: str, name: str) -> str:
    """``/lab`` + ``controller`` -> ``/lab/controller``."""
    return "/" + "/".join(p for p in (*namespace.strip("/").split("/"), name) if p)


def namespace_prefix(namespace: str) -> str:
    """What goes before a node's or topic's name: ``lab`` or ``/lab/`` -> ``/lab``, the root -> ``""``."""
    return join_name(namespace, "").rstrip("/")


def _ros_args(argv: Sequence[str]) -> tuple[list[str], str, dict[str, str]]:
    """(params files, namespace, ``-p`` values) of the ``--ros-args`` in ``argv``."""
    files: list[str] = []
    namespace = "/"
    params: dict[str, str] = {}
    ros = False
    it = iter(argv)
    for a in it:
        if a == "--ros-args":
            ros = True
        elif a == "--" and ros:
            ros = False
        elif ros and a == "--params-file":
            files.append(next(it, ""))
        elif ros and a in ("-r", "--remap"):
            rule = next(it, "")
            lhs, _, rhs = rule.partition(":=")
            if lhs.rsplit(":", 1)[-1] == "__ns" and rhs:
                namespace = rhs
        elif ros and a in ("-p", "--param"):
            lhs, _, rhs = next(it, "").partition(":=")
            params[lhs.rsplit(":", 1)[-1]] = rhs
    return files, namespace, params


def check_ros_args(argv: Sequence[str], nodes: Sequence[str]) -> None:
    """Check the ``--ros-args`` of a process hosting the package's ``nodes`` before rclpy reads them.

    Every params file as :func:`load_params_file` checks it, all of them
    together as rcl applies them (a later file over an earlier one), and the
    ``-p name:=value`` overrides, which rcl gives to every node of the process:
    a name none of ``nodes`` has is refused.
    """
    import yaml

    files, namespace, params = _ros_args(argv)
    entries: list[Entry] = []
    for f in files:
        entries += read_params_file(f)
    _unknown_node_entries(entries)
    known = {s.name for n in nodes for s in NODE_PARAMS[n]}
    for name in params:
        if name not in known and not is_ros_own(name):
            near = closest(name, known)
            hint = f" (did you mean {near!r}?)" if near else ""
            msg = f"-p {name}:=...: unknown parameter {name!r}{hint} for {', '.join(nodes)}"
            raise ConfigError(msg)
    for node in nodes:
        values = node_values(entries, node, join_name(namespace, node)) if entries else {}
        own = {s.name for s in NODE_PARAMS[node]}
        for name, text in params.items():
            if name in own:
                try:
                    values[name] = yaml.safe_load(text)
                except yaml.YAMLError:
                    values[name] = text
        try:
            CONFIGS[node].from_params(values)
        except ParameterError as exc:
            msg = f"{node}: {exc}"
            raise ConfigError(msg) from None
