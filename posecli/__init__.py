"""posecli: pose parametric body meshes (SMPL family, built-in bodies) from YAML pose specs.

>>> import posecli
>>> model = posecli.load_model("tiny")
>>> out = model.forward(pose=np.zeros((24, 3)))
>>> out.vertices.shape  # (V, 3)
"""

from .errors import PosecliError
from .formats import load_model
from .model import BodyModel, ModelOutput

__version__ = "0.1.0"

__all__ = ["BodyModel", "ModelOutput", "PosecliError", "__version__", "load_model"]
