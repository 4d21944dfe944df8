"""Face landmarks: CPU ray-cast rendering, MediaPipe detection, lifting onto the surface.

Public API:
    render, Camera, frame_mesh, RayTarget, RenderResult, render_heatmap_colors  (render.py)
    detect_landmarks, detect_landmarks_full                                     (pipeline.py)
    FaceDetector, detect_blendshapes, template_landmarks                        (detect.py)
    LandmarkSet, evaluate_anchors, load_landmarks_file                          (schema.py)
"""

from toporig_cli.landmarks.detect import (FaceDetector, detect_blendshapes,
                                          detect_image_landmarks, template_landmarks)
from toporig_cli.landmarks.pipeline import (LandmarkDetection, detect_landmarks,
                                            detect_landmarks_full)
from toporig_cli.landmarks.camera import Camera, frame_mesh
from toporig_cli.landmarks.render import RayTarget, RenderResult, render, render_heatmap_colors
from toporig_cli.landmarks.schema import (FORMAT, NUM_LANDMARKS, LandmarkSet,
                                          evaluate_anchors, load_landmarks_file)

__all__ = [
    "FORMAT", "NUM_LANDMARKS", "Camera", "FaceDetector", "LandmarkDetection", "LandmarkSet",
    "RayTarget", "RenderResult", "detect_blendshapes", "detect_image_landmarks",
    "detect_landmarks", "detect_landmarks_full", "evaluate_anchors", "frame_mesh",
    "load_landmarks_file", "render", "render_heatmap_colors", "template_landmarks",
]
