"""lzbench.pipeline: between the sensor and the network (Sections III-B to III-E of the LZDM paper).

mapping (full-resolution map, motion compensation, grid index), crop (Algorithm 1, training crops),
splits (what the runner calls), ortho (Algorithm 2), spherical (range images, KNN and NLA),
prelabel (Section III-C), registration (ICP scan-to-map when poses are missing or poor).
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
