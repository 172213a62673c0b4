"""The hardware rig (paper Sec. 4): serial protocol, bridge, virtual rig, config, replay.

The only part of mpajax that imports ``serial`` (inside :func:`bridge.open_port`). The controller is
``mpajax.controller_step`` run in float64 NumPy; the virtual rig's plant is ``mpajax.plant_vector_field``.
"""

from .bridge import BridgeResult as BridgeResult
from .bridge import run_bridge as run_bridge
from .config import DEFAULTS as DEFAULTS
from .config import ConfigError as ConfigError
from .config import RigConfig as RigConfig
from .config import load_config as load_config
from .crc import crc16 as crc16
from .harness import virtual_log as virtual_log
from .protocol import Command as Command
from .protocol import Decoder as Decoder
from .protocol import Hello as Hello
from .protocol import HelloRequest as HelloRequest
from .protocol import Sensor as Sensor
from .protocol import encode as encode
from .runlog import load_log as load_log
from .sample import RigController as RigController
from .sample import SampleStep as SampleStep
from .sample import vent_summary as vent_summary
from .virtual import VirtualRig as VirtualRig
