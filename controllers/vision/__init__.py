"""Vision for the laser-steering loop (paper Section V-B): laser-spot detection and tracking, F
by RANSAC with an uncalibrated rectification, ZNCC transfer of an operator's left-image path to
the right image, and the operator's path files. Units: px and grey levels in images. (Synthetic
images of the co-simulated plant are rendered in ``cosim.vision``.)"""

from controllers.vision.images import VisionError
from controllers.vision.operator_paths import (
                                               line_path,
                                               load_path,
                                               operator_curve,
                                               sine_path,
                                               spiral_path,
)
from controllers.vision.spot import SpotDetection, SpotTracker, detect_spot
from controllers.vision.stereo import StereoGeometry, epipolar_residuals, estimate_stereo_geometry
from controllers.vision.transfer import PathTransfer, transfer_path

__all__ = ["PathTransfer", "SpotDetection", "SpotTracker", "StereoGeometry", "VisionError",
           "detect_spot", "epipolar_residuals", "estimate_stereo_geometry", "line_path",
           "load_path", "operator_curve", "sine_path", "spiral_path", "transfer_path"]
