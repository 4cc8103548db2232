"""ROS message <-> numpy conversions, for rclpy messages and rosbags-deserialised messages alike.

Decoders duck-type on message fields, so they accept rclpy objects and rosbags dataclasses (ROS 1
or ROS 2); encoders build rclpy messages (message classes are imported lazily).
Colour arrays are BGR(A), like OpenCV; see :mod:`msg_adapters.images`.
"""

from msg_adapters.camera_info import CameraModel, camera_info_to_model, model_to_camera_info, stereo_baseline
from msg_adapters.clouds import array_to_pointcloud2, pack_rgb, pointcloud2_to_array, unpack_rgb
from msg_adapters.compressed import UnsupportedCompressionError, compressed_to_numpy, numpy_to_compressed
from msg_adapters.images import (
    ImageEncodingError,
    bgr_to_rgb,
    depth_as_metres,
    image_to_numpy,
    numpy_to_image,
)
from msg_adapters.imu import ImuMessageError, imu_to_numpy
from msg_adapters.poses import (
    matrix_to_odometry,
    matrix_to_pose,
    matrix_to_pose_stamped,
    matrix_to_transform_stamped,
    odometry_to_matrix,
    pose_stamped_to_matrix,
    pose_to_matrix,
    transform_stamped_to_matrix,
)
from msg_adapters.stamps import ns_to_stamp, stamp_to_ns

__all__ = [
    "CameraModel",
    "ImageEncodingError",
    "ImuMessageError",
    "UnsupportedCompressionError",
    "array_to_pointcloud2",
    "bgr_to_rgb",
    "camera_info_to_model",
    "compressed_to_numpy",
    "depth_as_metres",
    "image_to_numpy",
    "imu_to_numpy",
    "matrix_to_odometry",
    "matrix_to_pose",
    "matrix_to_pose_stamped",
    "matrix_to_transform_stamped",
    "model_to_camera_info",
    "ns_to_stamp",
    "numpy_to_compressed",
    "numpy_to_image",
    "odometry_to_matrix",
    "pack_rgb",
    "pointcloud2_to_array",
    "pose_stamped_to_matrix",
    "pose_to_matrix",
    "stereo_baseline",
    "stamp_to_ns",
    "transform_stamped_to_matrix",
    "unpack_rgb",
]
