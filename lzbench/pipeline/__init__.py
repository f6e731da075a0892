"""lzbench.pipeline: between the sensor and the network (Sections III-B to III-E of the LZDM paper).

mapping (full-resolution map, motion compensation, grid index), crop (Algorithm 1, training crops),
splits (what the runner calls), ortho (Algorithm 2), spherical (range images, KNN and NLA),
prelabel (Section III-C), registration (ICP scan-to-map when poses are missing or poor),
intensity (the common intensity scale imports map onto), drift (input statistics and their drift
from a checkpoint's training data), perturb (the perturbations of `lzbench sweep`).
"""

from lzbench.pipeline.ortho import OrthoProjection, backproject_ortho, normalise, project_ortho
from lzbench.pipeline.prelabel import prelabel
from lzbench.pipeline.spherical import (
    SENSOR_FOV,
    SphericalProjection,
    knn_backproject,
    nla_backproject,
    project_spherical,
)

__all__ = [
    "OrthoProjection",
    "SENSOR_FOV",
    "SphericalProjection",
    "backproject_ortho",
    "knn_backproject",
    "nla_backproject",
    "normalise",
    "prelabel",
    "project_ortho",
    "project_spherical",
]
