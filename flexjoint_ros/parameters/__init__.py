"""The nodes' parameters: the schema, one validator per node, the YAML file.

* :mod:`.schema` -- every parameter declared once (name, default, meaning, range);
* :mod:`.configs` -- one frozen dataclass per node validates a set of values;
* :mod:`.files` -- a ``ros__parameters`` YAML file read and checked.
"""

from flexjoint_ros.parameters.configs import (
    CONFIGS,
    ControllerConfig,
    HardwareConfig,
    LiveConfig,
    PlantConfig,
    RecorderConfig,
    gain_descriptors,
    offline_scenario,
    safe_gain_ranges,
)
from flexjoint_ros.parameters.files import load_params_file
from flexjoint_ros.parameters.schema import (
    CONTROLLER_PARAMS,
    EXECUTORS,
    HARDWARE_PARAMS,
    LIVE_PARAMS,
    NODE_PARAMS,
    PLANT_PARAMS,
    RECORDER_PARAMS,
    ParamSpec,
)

__all__ = [
    "CONFIGS",
    "CONTROLLER_PARAMS",
    "EXECUTORS",
    "HARDWARE_PARAMS",
    "LIVE_PARAMS",
    "NODE_PARAMS",
    "PLANT_PARAMS",
    "RECORDER_PARAMS",
    "ControllerConfig",
    "HardwareConfig",
    "LiveConfig",
    "ParamSpec",
    "PlantConfig",
    "RecorderConfig",
    "gain_descriptors",
    "load_params_file",
    "offline_scenario",
    "safe_gain_ranges",
]
