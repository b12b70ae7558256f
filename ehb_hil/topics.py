"""The rig's topic names (README topics table) and status names, in one place for the nodes and the bag tools.

No ROS import: the bag tools read and write bags without rclpy.
"""

TOPIC_REFERENCE = "/ehb/reference"
TOPIC_HALL = "/ehb/sensors/hall"
TOPIC_PUSH_ROD = "/ehb/sensors/push_rod"
TOPIC_COMMAND = "/ehb/command"
TOPIC_TRUTH = "/ehb/truth"
TOPIC_CONTROLLER_STATE = "/ehb/controller/state"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_CLOCK = "/clock"
#: The plant's fault states (diagnostic_msgs/DiagnosticArray, one status ``ehb_hil/fault/<kind>`` per
#: configured fault). Not in RIG_TOPICS: the recorder records every ``/ehb/**`` topic it discovers.
TOPIC_FAULTS = "/ehb/faults"
#: The status name of a fault kind on :data:`TOPIC_FAULTS` is this prefix and the kind
#: (:data:`ehb_hil.core.faults.FAULT_KINDS`): ``ehb_hil/fault/hall_dropout``.
FAULT_STATUS_PREFIX = "ehb_hil/fault/"
#: The recorder's progress (rosgraph_msgs/Clock): the latest /ehb/truth sample time whose messages are
#: on disk. A lockstep plant paces itself on it (``recorder_max_lead``). Node-scoped, not ``/ehb/**``:
#: it describes the recording, so it is not recorded.
TOPIC_RECORDER_WRITTEN = "/recorder/written"
#: The recorder's node name. A node that waits for the recorder (``wait_for_recorder``) looks for a
#: subscription of this node: a count would also be met by any other listener (a probe, a viewer),
#: and a sample published before the recorder matched it is lost to the bag.
RECORDER_NODE = "recorder"

#: Every topic of the rig, in the order of the README's table.
RIG_TOPICS: tuple[str, ...] = (TOPIC_REFERENCE, TOPIC_HALL, TOPIC_PUSH_ROD, TOPIC_COMMAND, TOPIC_TRUTH,
                               TOPIC_CONTROLLER_STATE, TOPIC_DIAGNOSTICS, TOPIC_CLOCK)
