"""A node's parameters declared from the specs, validated by one config class, applied post-set."""

from __future__ import annotations

import array
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from flexjoint_ros.errors import ConfigError, FlexjointError, ParameterError
from flexjoint_ros.parameters import NODE_PARAMS, ParamSpec, files

__all__ = ["ParameterBinding"]


def _descriptor(spec: ParamSpec, lo_hi: tuple[float, float] | None, constraint: str = "") -> ParameterDescriptor:
    desc = ParameterDescriptor(
        name=spec.name, description=spec.description, read_only=spec.read_only, additional_constraints=constraint
    )
    if lo_hi is not None and spec.type_name == "double":
        desc.floating_point_range = [FloatingPointRange(from_value=lo_hi[0], to_value=lo_hi[1], step=0.0)]
    elif lo_hi is not None and spec.type_name == "integer":
        desc.integer_range = [IntegerRange(from_value=int(lo_hi[0]), to_value=int(lo_hi[1]), step=1)]
    return desc


def _plain(value: Any) -> Any:
    """A double array set through the parameter service arrives as ``array.array('d')``: a list, as
    the params files and the validator have it (a live ``feedback_poles`` set was refused before)."""
    return list(value) if isinstance(value, array.array) else value


class ParameterBinding:
    """Declares a node's parameters from its specs and keeps a validated config.

    ``config_cls.from_params`` is the one validator: it checks the start-up
    values (``ConfigError`` naming the parameter), and every later set in the
    on-set callback (refused with its reason). Accepted values are applied in
    the post-set callback through ``on_change(old, new)``. ``describe(config)``
    gives ranges and constraints that depend on read-only values (k and tau
    on the rate): they replace the specs' own in the descriptors, so that
    rclpy enforces them and ``ros2 param describe`` shows them. After
    :meth:`fix_sim_time`, ``use_sim_time`` is refused with its reason.
    """

    def __init__(
        self,
        node: Node,
        specs: tuple[ParamSpec, ...],
        config_cls: Any,
        *,
        describe: Callable[[Any], dict[str, tuple[tuple[float, float], str]]] | None = None,
    ) -> None:
        self.node = node
        self.specs = {s.name: s for s in specs}
        self.kind = next(n for n, v in NODE_PARAMS.items() if v is specs)
        self.config_cls = config_cls
        self.on_change: Callable[[Any, Any], None] | None = None
        self._sim_time_fixed = False
        # rclpy keeps undeclared overrides only here. The entry point checked the
        # files by key (run_node); here, without knowing which entry a value came
        # from, a near miss of one of this node's names is a typo, and another
        # node's or ROS's own (a /** entry, a dump) is left alone.
        overrides = getattr(node, "_parameter_overrides", {})
        refused, _ = files.unknown_for(self.kind, overrides, strict=False)
        if refused:
            msg = f"{node.get_name()}: {'; '.join(refused)}; known: {sorted(self.specs)}"
            raise ConfigError(msg)
        # The package's own validator first, so that a bad start-up value gets
        # the rule in the package's words rather than rclpy's range message.
        try:
            config_cls.from_params({n: p.value for n, p in overrides.items() if n in self.specs})
        except ParameterError as exc:
            raise ConfigError(f"{node.get_name()}: {exc}") from None
        for spec in specs:
            try:
                node.declare_parameter(spec.name, spec.default, _descriptor(spec, spec.range))
            except (InvalidParameterTypeException, ParameterException) as exc:
                msg = f"{node.get_name()}: parameter {spec.name}: {exc}"
                raise ConfigError(msg) from None
        try:
            self.config = config_cls.from_params(self.values())
        except ParameterError as exc:
            raise ConfigError(f"{node.get_name()}: {exc}") from None
        for name, (lo_hi, constraint) in (describe(self.config) if describe else {}).items():
            desc = _descriptor(self.specs[name], lo_hi, constraint)
            desc.type = node.get_parameter(name).type_.value  # set_descriptor, unlike declare, wants it given
            node.set_descriptor(name, desc)
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)

    def fix_sim_time(self) -> None:
        """From now on refuse use_sim_time: flipping it would stop the loop's clock."""
        self._sim_time_fixed = True

    def values(self, changed: list[Parameter] | None = None) -> dict[str, Any]:
        vals = {n: _plain(self.node.get_parameter(n).value) for n in self.specs}
        for p in changed or []:
            if p.name in self.specs:
                vals[p.name] = _plain(p.value)
        return vals

    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        if self._sim_time_fixed and any(p.name == "use_sim_time" for p in params):
            return SetParametersResult(
                successful=False,
                reason="use_sim_time is fixed at start (lockstep sets it); restart the node to change it",
            )
        if not any(p.name in self.specs for p in params):
            return SetParametersResult(successful=True)
        try:
            for p in params:
                if p.name in self.specs:
                    self.specs[p.name].check_type(_plain(p.value))
            self.config_cls.from_params(self.values(params))
        except FlexjointError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        if not any(p.name in self.specs for p in params):
            return
        old, self.config = self.config, self.config_cls.from_params(self.values())
        changes = ", ".join(f"{p.name}={p.value!r}" for p in params if p.name in self.specs)
        self.node.get_logger().info(f"parameters set: {changes}")
        if self.on_change is not None:
            self.on_change(old, self.config)
