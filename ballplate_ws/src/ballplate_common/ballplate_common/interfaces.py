"""The topic contract shared by simulator, hardware nodes, controllers and tools.

Names are relative so that remapping (``--ros-args -r from:=to``) swaps hardware for simulation.
"""
JOINT_X = 'plate_x'            #: theta_x, rotation about the plate's x axis (drives the ball's y)
JOINT_Y = 'plate_y'            #: theta_y, rotation about the plate's y axis (drives the ball's x)
PLATE_FRAME = 'plate'
BALL_FRAME = 'ball'
WORLD_FRAME = 'world'

TOPIC_JOINT_STATES = 'plate/joint_states'      # sensor_msgs/JointState
TOPIC_EFFORT_COMMAND = 'plate/effort_command'  # sensor_msgs/JointState, one joint per message
TOPIC_BALL_STATE = 'ball/state'                # nav_msgs/Odometry, frame plate, child ball
TOPIC_GROUND_TRUTH = 'ground_truth/ball/state'
TOPIC_IMAGE = 'camera/image_raw'
TOPIC_CAMERA_INFO = 'camera/camera_info'

#: Which plate joint each ball axis's controller commands (the x-ball controller tilts about y).
JOINT_FOR_AXIS = {'x': JOINT_Y, 'y': JOINT_X}
