"""Default topic names, frame ids and QoS profiles of the graph (docs/reference.md); all remappable."""

IMAGE_RAW = "/ego/fisheye/image_raw"
IMAGE_COMPRESSED = "/ego/fisheye/image_raw/compressed"
CAMERA_INFO = "/ego/fisheye/camera_info"  # sensor_msgs/CameraInfo, equidistant (Kannala-Brandt)
CAMERA_ODOM = "/ego/camera/odom"
CAMERA_POSE = "/ego/camera/pose"
HEATMAPS = "/ego/heatmaps"
LOCAL_POSE = "/ego/local_pose"
LOCAL_POSE_OPTIMIZED = "/ego/local_pose/optimized"
GLOBAL_POSE = "/ego/global_pose"
GLOBAL_POSE_REFINED = "/ego/global_pose/refined"
GLOBAL_SKELETON = "/ego/global_skeleton"
GLOBAL_JOINTS = "/ego/global_joints"
GT_GLOBAL_POSE = "/ego/gt/global_pose"
DIAGNOSTICS = "/diagnostics"

# The DiagnosticStatus names each node publishes on DIAGNOSTICS.
ESTIMATOR_STATUS = "ego_pose_estimator: input"
OPTIMIZER_STATUS = "ego_global_optimizer: stream"

CAMERA_FRAME = "ego_fisheye"  # x right, y down, z forward
WORLD_FRAME = "world"

# Queue depths. Images: a short queue, since a stale frame is worth less than a fresh one.
# Poses and odometry: long enough to hold more than one 10-frame segment at 25 fps plus a burst,
# because the optimiser needs every frame of a segment and odometry on both sides of each stamp.
IMAGE_DEPTH = 5
# CameraInfo comes with every frame, or latched once (transient local): both match a volatile reader.
CAMERA_INFO_DEPTH = 5
# A camera input's reader history: one second at 25 fps, so that a subscription whose executor a
# busy machine stalls does not lose frames before its callback can count them (measured: 2 of
# 600 images lost from a history of 5 beside two busy loops).
IMAGE_INPUT_DEPTH = 25
POSE_DEPTH = 50
ODOMETRY_DEPTH = 200
MARKER_DEPTH = 5


def qos(depth, reliable=True):
    """A KEEP_LAST, VOLATILE profile of ``depth``.

    Reliable by default: with the shared-memory transport it costs nothing on loopback, and
    best-effort drops most large images with default Fast DDS settings. A reliable subscription
    does not match a best-effort publisher (many camera drivers publish best effort), so input
    subscriptions take ``reliable=False`` for those.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )
