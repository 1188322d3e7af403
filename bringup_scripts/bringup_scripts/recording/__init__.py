"""Recording and reading of rosbag2-compatible MCAP bags (docs/recording.md).

``BagWriter`` writes a bag directory from rclpy messages or CDR bytes without a ROS
graph; ``BagReader`` reads one back with ``mcap-ros2-support``; ``full_definition``
gives the complete ros2msg definition rosbag2 stores for a type.
"""

from bringup_scripts.recording.bag import BagWriter, install_signal_handlers
from bringup_scripts.recording.metadata import DEFAULT_QOS, METADATA_VERSION
from bringup_scripts.recording.msgdefs import BagError, full_definition, type_description_hash
from bringup_scripts.recording.reader import BagMessage, BagReader, TopicInfo
from bringup_scripts.recording.recover import recover

__all__ = [
    "DEFAULT_QOS",
    "METADATA_VERSION",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "TopicInfo",
    "full_definition",
    "install_signal_handlers",
    "recover",
    "type_description_hash",
]
