"""Recordings and sequences: RealSense recordings, ROS 1 / ROS 2 bags and TUM / 7-Scenes folders with poses, read as :class:`RecordedFrame` s and written back."""

from .frame import RecordedFrame
from .open import Recording, camera_kind_of, detect_kind, open_recording, read_frames
from .poses import nearest_pose, quaternion_to_matrix, read_trajectory, write_trajectory
from .realsense import RealSenseWriter, align_depth_to_colour

__all__ = ['RecordedFrame', 'Recording', 'open_recording', 'read_frames', 'detect_kind', 'camera_kind_of', 'read_trajectory', 'quaternion_to_matrix', 'nearest_pose', 'write_trajectory', 'RealSenseWriter', 'align_depth_to_colour']
