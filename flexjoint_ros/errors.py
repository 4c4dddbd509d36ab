"""Domain exceptions of flexjoint_ros.

Every error the package raises on bad input derives from :class:`FlexjointError`,
so a command line or a node can catch one type and print the message, which
always names the offending value and the rule it broke.
"""

from __future__ import annotations


class FlexjointError(Exception):
    """Base class of every flexjoint_ros error."""


class ParameterError(FlexjointError, ValueError):
    """A parameter value is out of its range, of the wrong type, or unknown."""


class StabilityError(ParameterError):
    """Parameters that would make the sampled loop unstable."""


class ConfigError(FlexjointError):
    """A parameters file that cannot be read, parsed or applied."""


class BagError(FlexjointError):
    """A bag that cannot be written or read as asked."""


class SimulationError(FlexjointError):
    """A simulation that could not be completed (an integrator that failed)."""


class MessageError(FlexjointError):
    """A message layout that this package cannot build or read."""


class RunError(FlexjointError):
    """A run that could not start or did not finish; the message names the node."""


class OutputError(FlexjointError):
    """An output directory that a command will not write into as asked."""


class ClusterError(FlexjointError):
    """A study that could not run on its Dask cluster (no scheduler, no workers, a chunk that kept failing)."""
