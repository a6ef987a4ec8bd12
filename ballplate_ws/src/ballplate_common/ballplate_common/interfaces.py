"""The topic contract shared by simulator, hardware nodes, controllers and tools.

Names are relative so that remapping (``--ros-args -r from:=to``) swaps hardware for simulation.
"""

JOINT_X = 'plate_x'  #: theta_x, rotation about the plate's x axis (drives the ball's y)
JOINT_Y = 'plate_y'  #: theta_y, rotation about the plate's y axis (drives the ball's x)
PLATE_FRAME = 'plate'
BALL_FRAME = 'ball'
WORLD_FRAME = 'world'

TOPIC_JOINT_STATES = 'plate/joint_states'  # sensor_msgs/JointState
TOPIC_EFFORT_COMMAND = 'plate/effort_command'  # sensor_msgs/JointState, one joint per message
TOPIC_BALL_STATE = 'ball/state'  # nav_msgs/Odometry, frame plate, child ball
TOPIC_GROUND_TRUTH = 'ground_truth/ball/state'
#: The vision node's estimates when the loop runs on the simulator's ball/state (camera open loop).
TOPIC_VISION_ESTIMATE = 'vision/ball/state'
TOPIC_IMAGE = 'camera/image_raw'
TOPIC_CAMERA_INFO = 'camera/camera_info'

#: Which plate joint each ball axis's controller commands (the x-ball controller tilts about y).
JOINT_FOR_AXIS = {'x': JOINT_Y, 'y': JOINT_X}

# --- Array layouts (the one place they are defined) ---------------------------------------
#: Reference of one ball axis, on ``reference/<axis>`` as sensor_msgs/JointState: header.stamp
#: is the time the reference is for, frame 'plate', ``name`` = these labels and ``position`` the
#: values: x_d and its first four time derivatives (m, m/s, ..., m/s^4).
TOPIC_REFERENCE = 'reference/{axis}'
REFERENCE_NAMES = ('d0', 'd1', 'd2', 'd3', 'd4')
#: Retarget the reference node to a fixed point (geometry_msgs/PointStamped, plate frame, m).
TOPIC_REFERENCE_GOAL = 'reference/goal'

#: A controller's internals on ``controller/<axis>/internals`` as sensor_msgs/JointState, stamped
#: with the sample they answer: ``name`` = these labels, ``position`` the values (N m for torques,
#: the gains of eq. 28, nn_active 1.0 or 0.0).
TOPIC_INTERNALS = 'controller/{axis}/internals'
INTERNALS_NAMES = ('tau', 'tau_afl', 'tau_nn', 'kp', 'ki', 'kd', 'nn_active')

AXES = ('x', 'y')

#: History depth of the graph's reliable writers: 2 s at 100 Hz. A reliable writer drops a sample
#: from its history once depth newer ones are queued, acknowledged or not, so a reader that stalls
#: (the recorder on a loaded machine) would lose samples with a shallow queue.
QUEUE_DEPTH = 200
